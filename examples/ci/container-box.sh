#!/bin/sh
# pipebot HIL in any Debian 12 container without SocketCAN (docs/ci.md): the CI system's own
# job script, or `docker run --rm -v "$PWD:/src" -w /src debian:bookworm sh examples/ci/container-box.sh`.
# Everything CAN runs inside pipebot's user-mode Linux box, where vcan0 is up.
set -eu
apt-get update
apt-get install -y --no-install-recommends python3-venv make gcc libc6-dev user-mode-linux kmod iproute2 can-utils
python3 -m venv .venv && .venv/bin/pip install -q . pytest
.venv/bin/pipebot vcan --status
.venv/bin/pipebot vcan -- .venv/bin/pipebot hil --scenario paper-3 --transport can --can-interface socketcan --can-channel vcan0 -o runs/paper-3-socketcan
# candump records the bus while the harness runs; both logs are the same frames.
.venv/bin/pipebot vcan -- sh -c 'candump -L vcan0 > runs/candump.log & dump=$!; sleep 0.5; .venv/bin/pipebot hil --scenario paper-1 --transport can --can-interface socketcan --can-channel vcan0 -o runs/paper-1-socketcan; kill $dump'
.venv/bin/pipebot vcan -- .venv/bin/pytest examples/ --pipebot-transport sil,can,socketcan --junitxml=hil.xml
