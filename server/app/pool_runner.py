# pool_runner.py: `python -m app.pool_runner`, the pool alone under the supervisor, without HTTP.
#
# The backend container of docker-compose.yml runs this: the same Settings and the same
# mpirun command line as the server would use, restarted when it dies or sticks. The
# frontend then connects to it with settings.pool_manage = false.
from __future__ import annotations

import asyncio
import logging
import signal

from app.core.metrics import Metrics
from app.core.settings import Settings
from app.progress import ProgressTracker
from app.supervisor import Supervisor, pool_command, prepare_upload_dir

log = logging.getLogger("shearwater.pool_runner")


async def run(settings: Settings) -> None:
    prepare_upload_dir(settings)
    supervisor = Supervisor(settings, Metrics(), ProgressTracker())
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    log.info("pool runner: %s", " ".join(pool_command(settings, settings.ranks)))
    supervisor.start()
    await stop.wait()
    await supervisor.stop()


def main() -> None:
    settings = Settings()
    if not settings.pool_manage:
        raise SystemExit("pool_runner needs SHEARWATER_POOL_MANAGE=true: it is the process that runs the pool")
    logging.basicConfig(level=settings.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    asyncio.run(run(settings))


if __name__ == "__main__":
    main()
