"""The protocol editor: every field of a protocol, checked as it is typed, a plot of the plan,
and saving as a new immutable version (one above the highest stored, or built in, for the name).

Messages come from the same validation the files get (`protocols.validate_protocol`), said in
the form's own labels (protocol_words.py) beside the field they name; a plan the finger cannot
make within its limits (`SessionRefused`) is shown too, and neither can be saved. Its keys
(Ctrl+S and the step keys) are bound on the clinic screen, which calls the actions here.
"""

from __future__ import annotations

import copy
import json
import math

from textual.app import ComposeResult
from textual.containers import Grid, Horizontal, Vertical, VerticalScroll
from textual.widgets import Button, DataTable, Input, Label, Select, Static

from app.tui.components.confirm import Confirm
from app.tui.components.protocol_words import FIELD_LABELS, FIELDS, message_in_words, problem_in_words
from app.tui.handles import ClinicHandle
from app.tui.messages import ProtocolSaved
from app.tui.plain import as_typed, kept, plain
from app.tui.text_charts import trajectory_plot
from protocols import (
    POSE_DEFAULTS_DEG,
    POSES,
    Protocol,
    ProtocolError,
    list_builtin_protocols,
    load_builtin_protocol,
    validate_protocol,
)
from protocols.finger_path import predicted_deg
from protocols.records import JOINTS

#: The step form's inputs: (input id, step field) for the timing, then one target per joint.
STEP_NUMBERS = [("s-hold", "hold_s"), ("s-transition", "transition_s"), ("s-speed", "max_speed_deg_s")]
STEP_TARGETS = [(f"s-{joint}", f"{joint}_deg") for joint in JOINTS]


def number(text: str, whole: bool) -> int | float | str:
    """The typed value as a number when it is one; otherwise the text, for validation to refuse."""
    text = text.strip()
    try:
        return int(text) if whole else float(text)
    except ValueError:
        return text


def shown(value) -> str:
    """A number as the form shows it (5.0 -> "5"); anything else as typed."""
    return f"{value:g}" if isinstance(value, float | int) else str(value)


class ProtocolEditor(VerticalScroll):
    def __init__(self, handle: ClinicHandle) -> None:
        super().__init__()
        self.handle = handle
        self.steps: list[dict] = []
        self.valid: Protocol | None = None
        self.source: str | None = None  # the protocol "Start from" loaded
        self.unchanged: dict | None = None  # the draft as loaded or last saved
        self.loaded_description: str | None = None  # the record's, which the field shows `as_typed`

    def compose(self) -> ComposeResult:
        with Horizontal(classes="row"):
            yield Label("Start from")
            yield Select([], compact=True, id="e-source", prompt="choose a protocol", allow_blank=True)
            yield Static(id="e-version", classes="help")
        with Horizontal(classes="row"):
            yield Label("Name")
            yield Input(compact=True, id="f-name")
            yield Static(id="err-name", classes="error")
        with Horizontal(classes="row"):
            yield Label("Description")
            yield Input(compact=True, id="f-description")
            yield Static(id="err-description", classes="error")
        with Grid(id="e-numbers"):
            for input_id, field, _, label in FIELDS:
                yield Label(label)
                yield Input(compact=True, id=input_id)
                yield Static(id=f"err-{field}", classes="error")
        yield Static("Range limits, ° (min / max)", classes="subtitle")
        with Grid(id="e-limits"):
            for joint in JOINTS:
                yield Label(joint.upper())
                yield Input(compact=True, id=f"f-{joint}-min")
                yield Input(compact=True, id=f"f-{joint}-max")
        yield Static(id="err-range_limits", classes="error")
        yield Static(
            "Poses, in order (select one to edit it; * a target set for this step, not the pose's own; "
            "holds: where the finger holds them, one tendon bending the PIP first)",
            classes="subtitle",
        )
        with Horizontal(id="e-steps-row"):
            yield DataTable(id="e-steps", cursor_type="row")
            with Vertical(id="e-step-form"):
                yield Label("Pose")
                yield Select([(p, p) for p in POSES], compact=True, id="s-pose", allow_blank=False)
                with Grid(id="e-step-times"):
                    yield Label("Hold, s")
                    yield Input(compact=True, id="s-hold")
                    yield Label("Transition, s")
                    yield Input(compact=True, id="s-transition", placeholder="from speed")
                    yield Label("or peak speed, °/s")
                    yield Input(compact=True, id="s-speed", placeholder="the cap")
                yield Label("Targets, ° (empty: the pose's own)")
                with Grid(id="e-step-targets"):
                    for input_id, _ in STEP_TARGETS:
                        yield Label(input_id.removeprefix("s-").upper())
                        yield Input(compact=True, id=input_id)
        with Horizontal(classes="buttons"):
            yield Button(compact=True, label="Add ^N", id="b-add")
            yield Button(compact=True, label="Remove ^R", id="b-remove")
            yield Button(compact=True, label="Up ^↑", id="b-up")
            yield Button(compact=True, label="Down ^↓", id="b-down")
        yield Static(id="err-steps", classes="error")
        yield Static(id="e-plot", classes="plot")
        with Horizontal(classes="buttons"):
            yield Button(compact=True, label="Save as new version ^S", id="b-save", variant="primary")
            yield Static(id="e-status", classes="status")

    def on_mount(self) -> None:
        self.query_one("#e-steps", DataTable).add_columns(
            "#", "Pose", "Hold s", "Move", "MCP°", "PIP°", "DIP°", "Holds°"
        )
        self.reload_sources()
        self.query_one("#e-source", Select).value = list_builtin_protocols()[-1]  # loads it (on_select_changed)

    def reload_sources(self) -> None:
        from db import protocol_versions

        names = sorted(set(list_builtin_protocols()) | {v.name for v in protocol_versions(self.handle.engine)})
        source = self.query_one("#e-source", Select)
        with self.prevent(Select.Changed):  # set_options empties the choice: put back the one shown
            source.set_options([(plain(as_typed(n)), n) for n in names])
            if self.source in names:
                source.value = self.source

    # -- loading ----------------------------------------------------------------------------

    def _latest(self, name: str) -> dict:
        from db import protocol_versions

        stored = protocol_versions(self.handle.engine, name)
        for version in reversed(stored):
            try:
                return validate_protocol(version.content, f"{name} v{version.version}").model_dump(mode="json")
            except ProtocolError:
                continue
        return load_builtin_protocol(name).model_dump(mode="json")

    def next_version(self, name: str) -> int:
        from db import protocol_versions

        highest = max((v.version for v in protocol_versions(self.handle.engine, name)), default=0)
        if name in list_builtin_protocols():
            highest = max(highest, load_builtin_protocol(name).version)
        return highest + 1

    def _load(self, name: str) -> None:
        data = self._latest(name)
        with self.prevent(Input.Changed):
            self.query_one("#f-name", Input).value = as_typed(data["name"])
            self.loaded_description = data.get("description", "")
            self.query_one("#f-description", Input).value = as_typed(self.loaded_description)
            for input_id, field, _, _ in FIELDS:
                self.query_one(f"#{input_id}", Input).value = f"{data[field]:g}"
            for joint in JOINTS:
                self.query_one(f"#f-{joint}-min", Input).value = f"{data['range_limits'][joint]['min_deg']:g}"
                self.query_one(f"#f-{joint}-max", Input).value = f"{data['range_limits'][joint]['max_deg']:g}"
        self.steps = [_step_as_edited(step) for step in data["steps"]]
        self._draw_steps(0)
        self.source = name
        self.unchanged = self.draft()
        self.query_one("#e-status", Static).update("")
        self.check()

    def on_select_changed(self, event: Select.Changed) -> None:
        if event.select.id == "e-source" and event.value not in (Select.NULL, self.source):
            self._start_from(event.value)
        elif event.select.id == "s-pose" and self._typed_into(event.select):
            self._edit_step()

    def _start_from(self, name: str) -> None:
        """Load `name`, after asking when that would drop unsaved changes."""
        if self.unchanged is None or self.draft() == self.unchanged:
            self._load(name)
            return

        def answered(discard: bool | None) -> None:
            if discard:
                self._load(name)
            else:
                with self.prevent(Select.Changed):
                    self.query_one("#e-source", Select).value = self.source

        self.app.push_screen(
            Confirm(
                f"Your changes to {as_typed(self.unchanged['name'])} are not saved. Start from {as_typed(name)} and "
                "lose them?",
                yes="Discard my changes",
                no="Keep editing",
            ),
            answered,
        )

    # -- steps ------------------------------------------------------------------------------

    def _selected(self) -> int:
        return self.query_one("#e-steps", DataTable).cursor_row

    def _draw_steps(self, select: int) -> None:
        table = self.query_one("#e-steps", DataTable)
        table.clear()
        for index, step in enumerate(self.steps):
            table.add_row(
                str(index + 1),
                plain(as_typed(step["pose"])),
                plain(as_typed(shown(step["hold_s"]))),
                plain(as_typed(_move(step))),
                *[plain(as_typed(target)) for target in _targets(step)],
                _holds(step),
            )
        if self.steps:
            table.move_cursor(row=max(0, min(select, len(self.steps) - 1)))

    def on_data_table_row_highlighted(self, event: DataTable.RowHighlighted) -> None:
        if not self.steps or event.cursor_row >= len(self.steps):
            return
        step = self.steps[event.cursor_row]
        targets = step.get("targets", {})
        with self.prevent(Input.Changed, Select.Changed):  # showing a step is not editing it
            self.query_one("#s-pose", Select).value = step["pose"]
            for input_id, field in STEP_NUMBERS:
                self.query_one(f"#{input_id}", Input).value = shown(step.get(field, ""))
            for (input_id, field), default in zip(STEP_TARGETS, POSE_DEFAULTS_DEG[step["pose"]], strict=True):
                target = self.query_one(f"#{input_id}", Input)
                target.value = shown(targets.get(field, ""))
                target.placeholder = f"{default:g}"  # the pose's own target

    def _edit_step(self) -> None:
        if not self.steps:
            return
        index = self._selected()
        step = {"pose": self.query_one("#s-pose", Select).value}
        for input_id, field in STEP_NUMBERS:
            text = self.query_one(f"#{input_id}", Input).value.strip()
            if text or field == "hold_s":
                step[field] = number(text, whole=False)
        targets = {
            field: number(text, whole=False)
            for input_id, field in STEP_TARGETS
            if (text := self.query_one(f"#{input_id}", Input).value.strip())
        }
        if targets:
            step["targets"] = targets
        self.steps[index] = step
        self._draw_steps(index)
        self.check()

    def action_add_step(self) -> None:
        index = self._selected() + 1 if self.steps else 0
        self.steps.insert(index, {"pose": "straight-hand", "hold_s": 5.0})
        self._draw_steps(index)
        self.check()

    def action_remove_step(self) -> None:
        if self.steps:
            index = self._selected()
            del self.steps[index]
            self._draw_steps(index)
            self.check()

    def action_move_step(self, offset: int) -> None:
        index = self._selected()
        other = index + offset
        if self.steps and 0 <= other < len(self.steps):
            self.steps[index], self.steps[other] = self.steps[other], self.steps[index]
            self._draw_steps(other)
            self.check()

    def on_button_pressed(self, event: Button.Pressed) -> None:
        actions = {
            "b-add": self.action_add_step,
            "b-remove": self.action_remove_step,
            "b-up": lambda: self.action_move_step(-1),
            "b-down": lambda: self.action_move_step(1),
            "b-save": self.action_save,
        }
        if event.button.id in actions:
            actions[event.button.id]()

    # -- checking ---------------------------------------------------------------------------

    def on_input_changed(self, event: Input.Changed) -> None:
        if event.input.id.startswith("s-"):
            if self._typed_into(event.input):
                self._edit_step()
        else:
            self.check()

    def _typed_into(self, widget) -> bool:
        """A change the therapist made (the widget has focus), not one from selecting a step."""
        focused = self.screen.focused
        return focused is not None and (focused is widget or widget in focused.ancestors)

    def draft(self) -> dict:
        name = self.query_one("#f-name", Input).value.strip()
        data = {
            "name": name,
            "version": self.next_version(name) if name else 1,
            "description": kept(self.query_one("#f-description", Input).value.strip(), self.loaded_description),
        }
        for input_id, field, whole, _ in FIELDS:
            data[field] = number(self.query_one(f"#{input_id}", Input).value, whole)
        data["range_limits"] = {
            joint: {
                "min_deg": number(self.query_one(f"#f-{joint}-min", Input).value, False),
                "max_deg": number(self.query_one(f"#f-{joint}-max", Input).value, False),
            }
            for joint in JOINTS
        }
        data["steps"] = copy.deepcopy(self.steps)
        return data

    def check(self) -> Protocol | None:
        """Validate the draft; put the message beside its field; plot it when it is good."""
        for static in self.query(".error"):
            static.update("")
        data = self.draft()
        self.query_one("#e-version", Static).update(plain(f"saves as version {data['version']}"))
        self.valid = None
        try:
            protocol = validate_protocol(data, "editor")
        except ProtocolError as error:
            self._show_error(error.where or "", error.problem)
            self.query_one("#e-plot", Static).update("")
            return None
        from exo_driver.runtime.session_builder import plan_refusal  # the driver only once a plan is checked

        refusal = plan_refusal(protocol)
        if refusal:
            self.query_one("#err-steps", Static).update(
                plain(f"This finger cannot make this plan: {as_typed(problem_in_words(refusal))}")
            )
            self.query_one("#e-plot", Static).update("")
            return None
        self.valid = protocol
        from protocols import build_trajectory

        trajectory = build_trajectory(protocol)
        top = max(protocol.range_limits.of(j).max_deg for j in JOINTS)
        self.query_one("#e-plot", Static).update(
            plain(
                "Plan: M = MCP, P = PIP, D = DIP (°) over the session\n"
                + trajectory_plot(trajectory.t_s, trajectory.targets_deg, width=80, height=10, top_deg=top)
            )
        )
        return protocol

    def _show_error(self, where: str, problem: str) -> None:
        field = where.split(".")[0].split("[")[0]
        target = f"#err-{field}" if field in {*FIELD_LABELS, "range_limits"} else "#err-steps"
        self.query_one(target, Static).update(plain(as_typed(message_in_words(where, problem))))

    def action_save(self) -> None:
        from db import store_protocol_version
        from db.errors import RecordError

        protocol = self.check()
        status = self.query_one("#e-status", Static)
        if protocol is None:
            status.update("Not saved: mend the field marked in red first.")
            return
        try:
            row = store_protocol_version(
                self.handle.engine,
                protocol.name,
                protocol.version,
                json.loads(protocol.model_dump_json()),
                signer=self.handle.signer,
            )
        except RecordError as error:
            status.update(plain(f"Not saved: {as_typed(error)}"))
            return
        self.source = row.name
        self.reload_sources()
        self.check()
        self.unchanged = self.draft()
        status.update(plain(f"Saved {as_typed(row.name)} version {row.version}."))
        self.post_message(ProtocolSaved())


def _step_as_edited(step: dict) -> dict:
    """A stored step without its empty fields (None), as the form edits it."""
    edited = {k: v for k, v in step.items() if v is not None and k != "targets"}
    targets = {k: v for k, v in (step.get("targets") or {}).items() if v is not None}
    return edited | ({"targets": targets} if targets else {})


def _move(step: dict) -> str:
    if "transition_s" in step:
        return f"{shown(step['transition_s'])} s"
    if "max_speed_deg_s" in step:
        return f"{shown(step['max_speed_deg_s'])}°/s"
    return "—"


def _targets(step: dict) -> list[str]:
    """Each joint's target: the step's own (marked *) or the pose's."""
    own = step.get("targets", {})
    return [
        f"{shown(own[f'{joint}_deg'])}*" if f"{joint}_deg" in own else f"{default:g}"
        for joint, default in zip(JOINTS, POSE_DEFAULTS_DEG[step["pose"]], strict=True)
    ]


def _holds(step: dict) -> str:
    """Where the nominal finger holds the step's targets, MCP/PIP/DIP (protocols/finger_path.py):
    one tendon bends the PIP and DIP, the PIP first. "—" while a target is not a number yet."""
    own = step.get("targets", {})
    values = [
        own.get(f"{joint}_deg", default) for joint, default in zip(JOINTS, POSE_DEFAULTS_DEG[step["pose"]], strict=True)
    ]
    if not all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in values):
        return "—"
    mcp, pip, dip = (float(v) for v in values)
    return "/".join(str(round(v)) for v in predicted_deg((mcp, pip, dip)))
