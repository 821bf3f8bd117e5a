"""What a browser's websocket messages may make viser do, checked before viser does it.

viser 1.1.1 trusts its clients in two places the console cannot reach through its API, so
this adapter sits between viser's websocket server and viser's own handlers (the ``GuiApi``
methods registered in ``GuiApi.__init__``, replaced here through the server's
``register_handler`` / ``unregister_handler``; ``viser/_gui_api.py``, ``viser/infra/_infra.py``):

* **Uploads.** ``_handle_file_transfer_start`` opens a buffer for any declared size from any
  client, watchers included, and ``_handle_file_transfer_part`` keeps every part until the
  count is reached; the console's handler (and its control check) only runs on the assembled
  bytes. :class:`UploadGuard` refuses a transfer at its start when the declared size is over
  the cap, the part count cannot be viser's client's (it sends 512 KiB parts), the file name
  is unprintable or long, the client already has one under way, or the session refuses the
  upload to that browser (``may_upload``: its control and role check); and while it runs it
  drops duplicate or out-of-range parts and ends a transfer whose parts go past the declared
  size. The browser is told why (``refuse``), and its upload button is freed.
* **Widget properties.** ``_handle_gui_updates`` sets any property a message names (options,
  label, visible, disabled, ...) and broadcasts it to every browser; viser's client only ever
  sends ``value``. :func:`only_values` drops every other property.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from planner.errors import MulticupError

DEFAULT_MAX_UPLOAD_BYTES = 64 * 2**20
"""Largest upload accepted (64 MiB). A 640 x 480 scene ``.npz`` with colour and ground truth
is 3-5 MB, a zipped Suction FCN folder about 2 MB; a 4096 x 4096 scene compresses to tens of
MB."""

MIN_PART_BYTES = 16 * 2**10
"""viser's client cuts a file into 512 KiB parts; a count implying parts under 16 KiB is not
its client (and a part costs the server a dictionary entry whatever its size)."""

MAX_FILENAME_CHARS = 255
"""A file name longer than a file system allows is not a file's name."""


@dataclass
class _Transfer:
    client: int
    size: int
    parts: int
    seen: set[int]
    received: int = 0


class UploadGuard:
    """Install the upload checks on ``server`` (a ``viser.ViserServer``).

    ``may_upload(client_id)`` raises :class:`~planner.errors.MulticupError` when that browser
    may not upload now (it is the session's own check, so logins and roles apply);
    ``refuse(client_id, message)`` tells the browser; ``max_bytes`` is the cap.
    """

    def __init__(
        self,
        server: Any,
        may_upload: Callable[[int], None],
        refuse: Callable[[int, str], None],
        max_bytes: int = DEFAULT_MAX_UPLOAD_BYTES,
    ) -> None:
        from viser import _messages

        if max_bytes < 1:
            raise MulticupError(f"upload cap: found {max_bytes} bytes, expected at least 1")
        self.server = server
        self.may_upload = may_upload
        self.refuse = refuse
        self.max_bytes = max_bytes
        self._lock = threading.Lock()
        self._transfers: dict[str, _Transfer] = {}
        gui = server.gui
        self._ws = gui._websock_interface
        self._start = gui._handle_file_transfer_start
        self._part = gui._handle_file_transfer_part
        self._messages = _messages
        # Replaced, not wrapped in front: viser's handler must never see a refused transfer.
        self._ws.unregister_handler(_messages.FileTransferStartUpload, self._start)
        self._ws.unregister_handler(_messages.FileTransferPart, self._part)
        self._ws.register_handler(_messages.FileTransferStartUpload, self._on_start)
        self._ws.register_handler(_messages.FileTransferPart, self._on_part)
        server.on_client_disconnect(lambda client: self._forget(int(client.client_id)))

    # -- the checks ------------------------------------------------------------------------
    def _why_not(self, client: int, message: Any) -> str:
        """Why the transfer ``message`` starts must be refused ("" if it may go on)."""
        size, parts, name = message.size_bytes, message.part_count, message.filename
        if message.source_component_uuid not in self.server.gui._gui_input_handle_from_uuid:
            return "upload: refused, the upload button it names does not exist"
        if not isinstance(size, int) or not 0 <= size <= self.max_bytes:
            return (
                f"upload {str(name)[:80]!r}: declared {size} bytes, expected at most "
                f"{self.max_bytes} ({self.max_bytes / 2**20:g} MiB)"
            )
        most = math.ceil(size / MIN_PART_BYTES)
        if not isinstance(parts, int) or not (parts == 0 if size == 0 else 1 <= parts <= most):
            return (
                f"upload {str(name)[:80]!r}: declared {parts} parts for {size} bytes, expected "
                f"1 to {most} (parts of at least {MIN_PART_BYTES} bytes)"
            )
        if not isinstance(name, str) or not 0 < len(name) <= MAX_FILENAME_CHARS:
            return f"upload: file name of {len(str(name))} characters, expected 1 to 255"
        if not name.isprintable():
            return f"upload {name[:80]!r}: the file name has control characters"
        with self._lock:
            busy = any(t.client == client for t in self._transfers.values())
        if busy:
            return f"upload {name[:80]!r}: refused, another upload from this browser is under way"
        try:
            self.may_upload(client)
        except MulticupError as exc:
            return str(exc)
        return ""

    def _on_start(self, client_id: Any, message: Any) -> None:
        client = int(client_id)
        why = self._why_not(client, message)
        if why:
            self._release_button(client, message)
            self.refuse(client, why)
            return
        with self._lock:
            self._transfers[message.transfer_uuid] = _Transfer(
                client, message.size_bytes, message.part_count, set()
            )
        self._start(client_id, message)
        if message.part_count == 0:
            self._forget_transfer(message.transfer_uuid)

    def _on_part(self, client_id: Any, message: Any) -> None:
        client = int(client_id)
        with self._lock:
            t = self._transfers.get(message.transfer_uuid)
            if t is None or t.client != client:
                return  # refused at its start, ended, or another browser's
            index, content = message.part_index, message.content
            if not isinstance(index, int) or not 0 <= index < t.parts or index in t.seen:
                return
            if not isinstance(content, bytes):
                return
            over = t.received + len(content) > t.size
            if not over:
                t.seen.add(index)
                t.received += len(content)
                done = len(t.seen) == t.parts
                if done:
                    del self._transfers[message.transfer_uuid]
        if over:
            self._abort(client, message.transfer_uuid, t.size)
            return
        self._part(client_id, message)

    def _abort(self, client: int, transfer_uuid: str, size: int) -> None:
        """The parts went past the declared size: drop what viser buffered, tell the browser."""
        self._forget_transfer(transfer_uuid)
        self.server.gui._current_file_upload_states.pop(transfer_uuid, None)
        self.refuse(client, f"upload: more than the declared {size} bytes arrived; upload dropped")

    # -- bookkeeping -----------------------------------------------------------------------
    def _forget_transfer(self, transfer_uuid: str) -> None:
        with self._lock:
            self._transfers.pop(transfer_uuid, None)

    def _forget(self, client: int) -> None:
        """A browser left: its transfers end (viser drops their buffers itself)."""
        with self._lock:
            for uuid in [u for u, t in self._transfers.items() if t.client == client]:
                del self._transfers[uuid]

    def in_flight(self) -> int:
        """Transfers under way (tests)."""
        with self._lock:
            return len(self._transfers)

    def _release_button(self, client: int, message: Any) -> None:
        """viser's client keeps its upload button busy, with a progress toast, until the
        server acknowledges every byte: acknowledge the refused transfer as finished (to this
        browser only) and hide the toast, so the refusal is what the operator reads."""
        handle = self.server.get_clients().get(client)
        if handle is None:
            return
        m = self._messages
        size = message.size_bytes if isinstance(message.size_bytes, int) else 0
        try:
            conn = handle._websock_connection
            conn.queue_message(
                m.FileTransferPartAck(
                    message.source_component_uuid, message.transfer_uuid, size, size
                )
            )
            conn.queue_message(m.RemoveNotificationMessage("upload-" + str(message.transfer_uuid)))
        except Exception:
            pass  # the browser is going away; nothing to free


def only_values(server: Any) -> None:
    """Make ``server`` (a ``viser.ViserServer``) take only ``value`` from a browser's widget
    update: viser would set, and broadcast to every browser, any property a message names
    (a dropdown's options, a button's visibility)."""
    from viser import _messages

    gui = server.gui
    ws = gui._websock_interface
    handle = gui._handle_gui_updates

    async def values_only(client_id: Any, message: Any) -> None:
        updates = message.updates
        if isinstance(updates, dict) and updates and set(updates) == {"value"}:
            await handle(client_id, message)

    ws.unregister_handler(_messages.GuiUpdateMessage, handle)
    ws.register_handler(_messages.GuiUpdateMessage, values_only)


__all__ = ["DEFAULT_MAX_UPLOAD_BYTES", "MIN_PART_BYTES", "UploadGuard", "only_values"]
