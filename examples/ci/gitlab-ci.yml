# pipebot HIL in GitLab CI: copy to .gitlab-ci.yml (docs/ci.md).
#
# GitLab's shared runners run jobs in containers whose kernel gives them no SocketCAN, so the
# job runs its CAN commands inside pipebot's user-mode Linux box (`pipebot vcan --`).
hil:
  image: debian:bookworm
  before_script:
    - apt-get update
    - apt-get install -y --no-install-recommends python3-venv make gcc libc6-dev user-mode-linux kmod iproute2 can-utils
    - python3 -m venv .venv && .venv/bin/pip install -q . pytest
  script:
    - .venv/bin/pipebot vcan --status
    - .venv/bin/pipebot vcan -- .venv/bin/pipebot hil --scenario paper-3 --transport can --can-interface socketcan --can-channel vcan0 -o runs/paper-3-socketcan
    - .venv/bin/pipebot vcan -- .venv/bin/pytest examples/ --pipebot-transport sil,can,socketcan --junitxml=hil.xml
  artifacts:
    when: always
    paths:
      - runs/
    reports:
      junit: hil.xml
