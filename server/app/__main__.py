# __main__.py: `python -m app` (with server/ on the path): start the service and print the URL to open.
from __future__ import annotations

import logging
import sys

import uvicorn

from app.core.guard import exposure_error
from app.core.settings import Settings
from app.pool_instance import endpoint_refusal


def main() -> int:
    settings = Settings()
    refusal = exposure_error(settings) or endpoint_refusal(settings)
    if refusal is not None:  # before uvicorn imports app.main, whose create_app refuses too
        print(f"Shearwater: {refusal}", file=sys.stderr, flush=True)
        return 2
    logging.basicConfig(level=settings.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    host = "127.0.0.1" if settings.host in ("0.0.0.0", "::") else settings.host
    url = f"http://{host}:{settings.port}/"
    print(f"Shearwater: open {url}  (API docs {url}docs; pool: {settings.ranks} ranks on "
          f"{', '.join(str(d) for d in settings.pool_data_dirs)})", flush=True)
    # loop and http stay "auto": uvicorn[standard] brings uvloop and httptools, and "auto" picks them.
    uvicorn.run("app.main:app", host=settings.host, port=settings.port, log_level=settings.log_level,
                access_log=settings.access_log, ws_max_size=settings.ws_max_message_bytes,
                ws_per_message_deflate=settings.ws_per_message_deflate)
    return 0


if __name__ == "__main__":
    sys.exit(main())
