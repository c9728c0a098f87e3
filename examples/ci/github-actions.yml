# pipebot HIL in GitHub Actions: copy to .github/workflows/hil.yml (docs/ci.md).
#
# Two jobs, the same tests:
#   native-vcan  on the runner's own kernel: Ubuntu runners have SocketCAN; the vcan module
#                comes in linux-modules-extra, and the job makes vcan0 as root.
#   box          in a Debian container, whose kernel gives it no SocketCAN: `pipebot vcan --`
#                runs the commands inside a user-mode Linux kernel with vcan0 up.
name: hil
on: [push, pull_request]

jobs:
  native-vcan:
    runs-on: ubuntu-24.04
    steps:
      - uses: actions/checkout@v4
      - name: SocketCAN vcan0 on the runner
        run: |
          sudo apt-get update
          sudo apt-get install -y --no-install-recommends "linux-modules-extra-$(uname -r)" can-utils
          sudo modprobe vcan
          sudo ip link add dev vcan0 type vcan
          sudo ip link set up vcan0
      - name: Install pipebot
        run: python3 -m venv .venv && .venv/bin/pip install -q . pytest
      - name: The paper's scenario over vcan0
        run: .venv/bin/pipebot hil --scenario paper-3 --transport can --can-interface socketcan --can-channel vcan0 -o runs/paper-3-socketcan
      - name: Our own HIL tests, through the pipebot pytest plug-in
        run: .venv/bin/pytest examples/ --pipebot-transport sil,can,socketcan --junitxml=hil.xml
      - uses: actions/upload-artifact@v4
        if: always()
        with:
          name: hil
          path: |
            hil.xml
            runs/

  box:
    runs-on: ubuntu-24.04
    container: debian:bookworm
    steps:
      - uses: actions/checkout@v4
      - name: Debian packages (the box, compilers, can-utils)
        run: |
          apt-get update
          apt-get install -y --no-install-recommends python3-venv make gcc libc6-dev user-mode-linux kmod iproute2 can-utils
      - name: Install pipebot
        run: python3 -m venv .venv && .venv/bin/pip install -q . pytest
      - name: What this container offers
        run: .venv/bin/pipebot vcan --status
      - name: The paper's scenario over vcan0, inside the box
        run: .venv/bin/pipebot vcan -- .venv/bin/pipebot hil --scenario paper-3 --transport can --can-interface socketcan --can-channel vcan0 -o runs/paper-3-socketcan
      - name: Our own HIL tests, inside the box
        run: .venv/bin/pipebot vcan -- .venv/bin/pytest examples/ --pipebot-transport sil,can,socketcan --junitxml=hil.xml
      - uses: actions/upload-artifact@v4
        if: always()
        with:
          name: hil-box
          path: |
            hil.xml
            runs/
