"""`ConnectScreen`: a dialog to change the rig profile and the transport without leaving the console."""

from __future__ import annotations

from textual.app import ComposeResult
from textual.containers import Horizontal, Vertical
from textual.screen import ModalScreen
from textual.widgets import Button, Input, Label, Static

from bench.session import resolve_profile
from bench.start import TRANSPORT_HELP
from drivers.errors import BenchError
from drivers.profiles import shipped
from drivers.transports import split_url


class ConnectScreen(ModalScreen[tuple[str, str] | None]):
    """Asks for a rig (a shipped profile's name or a .toml path) and a transport URL.

    Dismissed with ``(rig, transport)`` once both are usable (the profile reads, the scheme
    is known), or None when cancelled (Escape).

    Args:
        rig: the rig connected now.
        transport: the transport connected now.
    """

    DEFAULT_CSS = """
    ConnectScreen { align: center middle; }
    ConnectScreen > Vertical { width: 76; height: auto; border: round $accent; padding: 0 1;
                               background: $surface; }
    ConnectScreen Input { width: 1fr; }
    ConnectScreen #connect-error { color: $error; height: auto; }
    ConnectScreen .help { color: $text-muted; height: auto; }
    ConnectScreen Horizontal { height: auto; }
    """
    BINDINGS = [("escape", "cancel", "Cancel")]

    def __init__(self, rig: str, transport: str) -> None:
        super().__init__()
        self._rig, self._transport = rig, transport

    def compose(self) -> ComposeResult:
        """The two fields, their help, the error line and the buttons."""
        with Vertical():
            yield Label("connect to a rig (the run in progress must have ended)")
            yield Input(self._rig, id="connect-rig", placeholder="rig")
            yield Static(f"shipped: {', '.join(shipped())}, or a path to a .toml profile", classes="help")
            yield Input(self._transport, id="connect-transport", placeholder="transport")
            yield Static(TRANSPORT_HELP, classes="help")
            yield Static("", id="connect-error")
            with Horizontal():
                yield Button("Connect", id="connect-ok", variant="primary")
                yield Button("Cancel", id="connect-cancel")

    def on_button_pressed(self, event: Button.Pressed) -> None:
        """Connect or cancel."""
        if event.button.id == "connect-ok":
            self.action_connect()
        else:
            self.dismiss(None)

    def on_input_submitted(self, event: Input.Submitted) -> None:
        """Enter in either field connects."""
        self.action_connect()

    def action_connect(self) -> None:
        """Check the rig and transport; dismiss with them, or say what is wrong."""
        rig = self.query_one("#connect-rig", Input).value.strip()
        transport = self.query_one("#connect-transport", Input).value.strip()
        try:
            resolve_profile(rig, None)
            split_url(transport)
        except BenchError as exc:
            self.query_one("#connect-error", Static).update(str(exc))
            return
        self.dismiss((rig, transport))

    def action_cancel(self) -> None:
        """Leave the connection as it is."""
        self.dismiss(None)
