#!/usr/bin/env bash
# two_hosts.sh: the pool across two hosts made on this machine (network namespaces), as root; see
# scripts/two_hosts.py. Ends with `two hosts: R ranks on H hosts, B bytes crossed the link, images equal: yes|no`.
#
#   sudo bash scripts/two_hosts.sh [--ranks 2] [--frames 8]
#   sudo bash scripts/two_hosts.sh --measure-link        # results/multihost/link.{md,json}
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
exec "$ROOT/.venv/bin/python" "$ROOT/scripts/two_hosts.py" "$@"
