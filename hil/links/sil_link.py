"""The sil link: the firmware application stepped in-process, no link at all."""
from __future__ import annotations

import collections

from pipebot.hil.contract.port import Msg
from pipebot.hil.links.sil_library import SilApp


class SilLink:
    """The firmware application stepped in-process: answers are ready at once."""

    name = "sil"

    def __init__(self, app: SilApp) -> None:
        self._app = app
        self._rx: collections.deque[Msg] = collections.deque()

    def send(self, can_id: int, data: bytes) -> None:
        self._rx.extend(self._app.on_message(can_id, data))

    def recv(self, timeout: float) -> Msg | None:
        return self._rx.popleft() if self._rx else None

    def close(self) -> None:
        self._rx.clear()
