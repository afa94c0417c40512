"""`ProcedureForm`: one procedure's options as a form that validates as the operator types."""

from __future__ import annotations

from typing import Any

from textual.app import ComposeResult
from textual.containers import Horizontal, VerticalScroll
from textual.message import Message
from textual.widgets import Checkbox, Input, Label, Select, Static

from bench.procedures.spec import ProcedureSpec
from drivers.profile import RigProfile
from tui.options import OptionField, OptionValidator, option_fields


class ProcedureForm(VerticalScroll):
    """A field per setting of ``bench run <spec.name>``, pre-filled with its default.

    Args:
        spec: the procedure whose settings the form edits.
        rig: the connected rig's profile (its ``[defaults.<procedure>]`` table fills the form).
    """

    DEFAULT_CSS = """
    ProcedureForm { height: 1fr; }
    ProcedureForm .field { height: auto; }
    ProcedureForm .field Label { text-style: bold; }
    ProcedureForm .field Input, ProcedureForm .field Select { width: 24; }
    ProcedureForm .field Input.-invalid { background: $error 30%; }
    ProcedureForm .field .help { width: 1fr; padding: 0 0 0 1; color: $text-muted; }
    ProcedureForm .field .help.-error { color: $error; text-style: bold; }
    ProcedureForm .section { padding: 0 0 0 0; color: $accent; text-style: bold; }
    """

    class Validity(Message):
        """The form became valid or invalid.

        Attributes:
            form: the form.
            valid: whether every field holds a value its option accepts.
        """

        def __init__(self, form: ProcedureForm, valid: bool) -> None:
            super().__init__()
            self.form, self.valid = form, valid

        @property
        def control(self) -> ProcedureForm:
            """The form (for ``on(…, selector)``)."""
            return self.form

    def __init__(self, spec: ProcedureSpec, rig: RigProfile | None = None, *, id: str | None = None) -> None:
        super().__init__(id=id)
        self.spec = spec
        """The procedure."""
        self.fields = option_fields(spec, rig)
        """The options shown, the procedure's own first."""
        self._errors: dict[str, str] = {}

    def field_id(self, field: OptionField) -> str:
        """The DOM id of a field's input widget (``opt-play-cycles``)."""
        return f"opt-{self.spec.name}-{field.dest.replace('_', '-')}"

    def compose(self) -> ComposeResult:
        """One row per option: its flag, an input pre-filled with the default, its help."""
        own_done = False
        label_width = max(len(f.flag) for f in self.fields) + 2
        yield Static(f"{self.spec.name} — {self.spec.help}", classes="section")
        for field in self.fields:
            if not field.own and not own_done:
                own_done = True
                yield Static("run", classes="section")
            with Horizontal(classes="field"):
                label = Label(field.flag)
                label.styles.width = label_width
                yield label
                yield self._editor(field)
                yield Static(field.help, classes="help", id=f"{self.field_id(field)}-help")

    def _editor(self, field: OptionField):
        if field.kind == "flag":
            return Checkbox(value=bool(field.default), compact=True, id=self.field_id(field))
        if field.kind == "choice":
            default = field.default
            return Select([(str(c), c) for c in field.choices],
                          value=Select.NULL if default is None else default, allow_blank=default is None,
                          compact=True, id=self.field_id(field))
        return Input(field.default_text, placeholder="default" if not field.default_text else "",
                     validators=[OptionValidator(field)], validate_on=["changed", "blur", "submitted"],
                     compact=True, id=self.field_id(field))

    def on_input_changed(self, event: Input.Changed) -> None:
        """Show the option's complaint (or its help) under the field and report validity."""
        field = self._field_of(event.input.id)
        if field is None:
            return
        result = event.validation_result
        help_ = self.query_one(f"#{self.field_id(field)}-help", Static)
        if result is not None and not result.is_valid:
            self._errors[field.dest] = "; ".join(result.failure_descriptions)
            help_.update(self._errors[field.dest])
            help_.add_class("-error")
        else:
            self._errors.pop(field.dest, None)
            help_.update(field.help)
            help_.remove_class("-error")
        self.post_message(self.Validity(self, self.valid))

    @property
    def valid(self) -> bool:
        """True when every field's value is accepted by its option."""
        return not self._errors

    @property
    def errors(self) -> dict[str, str]:
        """Each invalid option's complaint, by dest."""
        return dict(self._errors)

    def values(self) -> dict[str, Any]:
        """Every field's value by setting name (the procedure's own and the run's).

        Raises:
            BadValue: a field holds a value its setting refuses.
        """
        out: dict[str, Any] = {}
        for field in self.fields:
            widget = self.query_one(f"#{self.field_id(field)}")
            if isinstance(widget, Checkbox):
                out[field.dest] = bool(widget.value)
            elif isinstance(widget, Select):
                out[field.dest] = field.default if widget.value is Select.NULL else widget.value
            else:
                out[field.dest] = field.convert(widget.value)
        return out

    def _field_of(self, widget_id: str | None) -> OptionField | None:
        return next((f for f in self.fields if self.field_id(f) == widget_id), None)

