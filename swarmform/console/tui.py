"""Live status TUI (textual): one row per agent, swarm-wide operator state and warnings.

Rendering is decoupled from ingestion: Zenoh threads only write into
`SwarmStatus`; a 5 Hz timer takes a snapshot and updates the table cells in
place (rows are added once, never rebuilt), which keeps the UI responsive at 16+
agents even though states arrive at 10 Hz × N. Key presses go to a
`KeyboardDevice` that the control loop polls on its own thread.

The key legend at the bottom and the `?` overlay are generated from the active mapping
profile (`console.legend`), so they show the keys that really fly the swarm.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import ClassVar

from rich.text import Text
from textual.app import App, ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import VerticalScroll
from textual.css.query import NoMatches
from textual.events import Key
from textual.screen import ModalScreen
from textual.widgets import DataTable, Static

from swarmform.console.commands import short_seq
from swarmform.console.devices import KeyboardDevice
from swarmform.console.legend import help_text, legend, legend_line
from swarmform.console.mapping import Profile
from swarmform.console.status import AgentRow, SwarmSnapshot, SwarmStatus

REFRESH_HZ = 5.0
COLUMNS: tuple[tuple[str, str], ...] = (
    ("id", "agent"),
    ("alive", "alive"),
    ("mode", "mode"),
    ("vehicle", "vehicle"),
    ("alt", "alt m"),
    ("eta", "η (φ°, sx, sy, tx m, ty m)"),
    ("dist", "|η−η̄|"),
    ("loss", "loss %"),
    ("lat", "lat ms"),
    ("margin", "margin m"),
    ("cons", "constr"),
    ("guard", "guard"),
    ("missed", "missed"),
    ("ack", "mode ack"),
    ("age", "state age s"),
)
PARAM_LABELS = ("φ̇", "ṡx", "ṡy", "ṫx", "ṫy")
MODE_STYLES = {
    "active": "green",
    "idle": "dim",
    "hold": "yellow",
    "landing": "yellow",
    "landed": "cyan",
    "estop": "bold red",
    "failsafe_hold": "bold red",
    "failsafe_land": "bold red",
    "takeover": "bold red",
}


def _fmt(x: float | None, spec: str = ".2f") -> str:
    return "–" if x is None or not math.isfinite(x) else format(x, spec)


def _flag(b: bool | None, yes: str = "yes", no: str = "no") -> Text:
    if b is None:
        return Text("?", style="dim")
    return Text(yes, style="green") if b else Text(no, style="bold red")


def vehicle_cell(armed: bool | None, airborne: bool | None) -> Text:
    """airborne / armed (on the ground or climbing) / disarmed (on the ground, landed)."""
    if airborne:
        return Text("airborne", style="green")
    if armed:
        return Text("armed", style="yellow")
    if armed is None and airborne is None:
        return Text("?", style="dim")
    return Text("disarmed", style="cyan")


def ack_cell(acked: int | None, issued: int | None) -> str | Text:
    """ "ok" when the agent has the newest command, else how it stands."""
    if issued is None:
        return "–" if acked is None else short_seq(acked)
    if acked is not None and acked >= issued:
        return Text("ok", style="green")
    return Text("none" if acked is None else f"behind {issued - acked}", style="bold yellow")


def row_cells(r: AgentRow, issued_seq: int | None = None) -> dict[str, str | Text]:
    """Cell text per column key for one agent (pure, used by tests and the table)."""
    eta = (
        "–"
        if r.eta is None
        else f"{math.degrees(r.eta[0]):6.1f} {r.eta[1]:5.2f} {r.eta[2]:5.2f} "
        f"{r.eta[3]:6.2f} {r.eta[4]:6.2f}"
    )
    cons: str | Text = "–"
    if r.min_margin_m is not None or r.constraint_active:
        cons = Text("ACTIVE", style="yellow") if r.constraint_active else "free"
    if r.infeasible:
        cons = Text("INFEAS", style="bold red")
    if r.holding:
        cons = Text("HOLD", style="bold red")
    elif r.morph_progress is not None:
        cons = Text(f"morph {r.morph_progress:.0%}", style="cyan")
    guard: str | Text = "–" if r.guard_acted is None else str(r.guard_acted)
    if r.guard_acted:
        guard = Text(str(r.guard_acted), style="bold yellow")
    age_s = r.state_age_s if r.state_age_s is not None else r.telemetry_age_s
    return {
        "id": r.agent_id,
        "alive": _flag(r.alive, "alive", "LOST"),
        "mode": Text(r.mode, style=MODE_STYLES.get(r.mode, "")) if r.mode else "–",
        "vehicle": vehicle_cell(r.armed, r.airborne),
        "alt": _fmt(r.altitude_m, ".1f"),
        "eta": eta,
        "dist": _fmt(r.consensus_distance, ".3f"),
        "loss": _fmt(r.loss_pct, ".1f"),
        "lat": _fmt(r.latency_ms, ".1f"),
        "margin": _fmt(r.min_margin_m, ".2f"),
        "cons": cons,
        "guard": guard,
        "missed": "–" if r.missed_ticks is None else str(r.missed_ticks),
        "ack": ack_cell(r.mode_seq_acked, issued_seq),
        "age": _fmt(age_s, ".1f"),
    }


def swarm_text(s: SwarmSnapshot, swarm_name: str) -> Text:
    """The swarm-wide panel (pure): a pending confirmation and the deadman hint stand out."""
    op = s.operator
    rates = "  ".join(
        f"{lbl}={v:+.2f}" for lbl, v in zip(PARAM_LABELS, op.commanded_rate, strict=True)
    )
    sticks = "  ".join(f"{k}={v:+.2f}" for k, v in sorted(op.controls.items()) if v != 0.0)
    mean = (
        "–"
        if s.consensus_eta is None
        else f"φ={math.degrees(s.consensus_eta[0]):.1f}° s=({s.consensus_eta[1]:.2f}, "
        f"{s.consensus_eta[2]:.2f}) t=({s.consensus_eta[3]:.2f}, {s.consensus_eta[4]:.2f})"
    )
    alive = sum(1 for r in s.rows if r.alive)
    lines = [
        f"swarm {swarm_name}   agents alive {alive}/{len(s.rows)}   shape {op.shape}   "
        f"input {op.device}{'' if op.device_connected else ' (DISCONNECTED)'}"
        + (f"   script {op.script}" if op.script else ""),
        f"deadman {'HELD' if op.deadman_held else 'released'}   commanded {rates}",
        f"consensus η̄ {mean}   last command {op.last_command or '–'}",
        f"controls {sticks or '(all at rest)'}",
    ]
    if op.unacked:
        lines.append("awaiting ack: " + "; ".join(op.unacked))
    text = Text("\n".join(lines))
    for line in (op.prompt, op.hint):
        if line:
            text.append("\n")
            text.append(f"▶ {line}", style="bold black on yellow")
    return text


class HelpScreen(ModalScreen[None]):
    """The `?` overlay: every key of the profile in words; ESC or ? closes it."""

    CSS = """
    HelpScreen { align: center middle; }
    #help { width: 100; max-width: 100%; height: auto; max-height: 90%;
            border: round $accent; padding: 1 2; background: $panel; }
    #help-text { width: 100%; height: auto; }
    """
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("escape", "close", "close"),
        Binding("question_mark", "close", "close"),
    ]

    def __init__(self, text: str) -> None:
        super().__init__()
        self._text = text

    def compose(self) -> ComposeResult:
        with VerticalScroll(id="help"):
            yield Static(self._text, id="help-text")

    def action_close(self) -> None:
        self.dismiss(None)


class OperatorApp(App[int]):
    """The console. `status` is read-only here; `keyboard` (optional) receives key presses."""

    CSS = """
    #swarm { height: auto; padding: 0 1; border: round $accent; }
    #agents { height: 1fr; }
    #warnings { height: auto; max-height: 10; padding: 0 1; border: round $warning; }
    #legend { height: auto; padding: 0 1; background: $boost; }
    """
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("ctrl+c", "quit", "quit", priority=True),
        Binding("ctrl+q", "quit", "quit", priority=True),
        Binding("question_mark", "help", "all keys"),
    ]

    def __init__(
        self,
        status: SwarmStatus,
        now_s: Callable[[], float],
        swarm_name: str,
        keyboard: KeyboardDevice | None = None,
        stop: threading.Event | None = None,
        refresh_hz: float = REFRESH_HZ,
        profile: Profile | None = None,
        deadman_required: bool = True,
        title: str | None = None,
    ) -> None:
        """`profile`: the mapping profile of the input device, whose keys the legend shows."""
        super().__init__()
        self.status = status
        self._now_s = now_s
        self.swarm_name = swarm_name
        self.keyboard = keyboard
        self.stop = stop if stop is not None else threading.Event()
        self._refresh_hz = refresh_hz
        self.refresh_count = 0
        self.refresh_durations_s: deque[float] = deque(maxlen=256)
        """How long each refresh took (diagnostic: the 16-agent budget is ≪ 1/REFRESH_HZ)."""
        self.last_snapshot: SwarmSnapshot | None = None
        self.legend_text = legend_line(legend(profile, deadman_required))
        self.help_text = help_text(profile, deadman_required)
        self._title = title or f"swarmform operator — {swarm_name}"

    def compose(self) -> ComposeResult:
        yield Static("", id="swarm")
        yield DataTable(id="agents", zebra_stripes=True, cursor_type="row")
        yield Static("", id="warnings")
        yield Static(Text(self.legend_text), id="legend")

    def on_mount(self) -> None:
        self.title = self._title
        table = self.query_one("#agents", DataTable)
        for key, label in COLUMNS:
            table.add_column(label, key=key)
        self.set_interval(1.0 / self._refresh_hz, self.refresh_view)
        self.refresh_view()

    def refresh_view(self) -> None:
        """Snapshot and update in place (add rows once, update changed cells only)."""
        if self.stop.is_set():
            self.exit(0)
            return
        try:
            table = self.query_one("#agents", DataTable)
        except NoMatches:
            # The app is closing: its screens are pruned before its own refresh timer stops.
            return
        t0_s = time.perf_counter()
        snap = self.status.snapshot(self._now_s())
        self.last_snapshot = snap
        existing = {str(k.value) for k in table.rows}
        for r in snap.rows:
            cells = row_cells(r, snap.operator.last_mode_seq)
            if r.agent_id not in existing:
                table.add_row(*(cells[k] for k, _ in COLUMNS), key=r.agent_id)
                continue
            for key, _label in COLUMNS[1:]:
                if table.get_cell(r.agent_id, key) != cells[key]:
                    # update_width: a cell that grows (e.g. "–" → "failsafe_hold") widens its
                    # column instead of being cut to the width of the first value.
                    table.update_cell(r.agent_id, key, cells[key], update_width=True)
        self.query_one("#swarm", Static).update(swarm_text(snap, self.swarm_name))
        warn = self.query_one("#warnings", Static)
        if snap.warnings:
            warn.update(Text("\n".join(f"⚠ {w}" for w in snap.warnings), style="yellow"))
        else:
            warn.update(Text("no warnings", style="green"))
        self.refresh_count += 1
        self.refresh_durations_s.append(time.perf_counter() - t0_s)

    def on_key(self, event: Key) -> None:
        if self.keyboard is not None and not isinstance(self.screen, HelpScreen):
            self.keyboard.press(event.key)

    def action_help(self) -> None:
        if not isinstance(self.screen, HelpScreen):
            self.push_screen(HelpScreen(self.help_text))

    def action_quit(self) -> None:  # type: ignore[override]
        self.stop.set()
        self.exit(0)
