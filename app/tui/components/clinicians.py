"""Clinicians, for an admin: the list with each account's state, and a form that adds one (an
admin's key vouches for theirs), disables or enables, unlocks, or resets a passphrase.

Every change goes through db.accounts with the logged-in admin's key; the record refuses a
non-admin's, and the clinic screen shows this tab to admins only. A passphrase is typed twice
and never shown.
"""

from __future__ import annotations

from textual.app import ComposeResult
from textual.containers import Horizontal, Vertical
from textual.widgets import Button, DataTable, Input, Label, Static, Switch

from app.tui.components.login import sentence
from app.tui.handles import ClinicHandle
from app.tui.plain import as_typed, plain

PASSPHRASE_FIELDS = ("#c-passphrase", "#c-repeat")


class CliniciansPane(Horizontal):
    def __init__(self, handle: ClinicHandle) -> None:
        super().__init__()
        self.handle = handle

    def compose(self) -> ComposeResult:
        with Vertical(id="clinician-list"):
            yield DataTable(id="clinicians-table", cursor_type="row", zebra_stripes=True)
            yield Static(
                "Locked: too many wrong passphrases, or no passphrase in the record; Unlock, or Reset "
                "the passphrase. What a disabled clinician signed stays valid.",
                classes="help",
            )
        with Vertical(id="clinician-form", classes="form"):
            yield Static("Add or change a clinician", classes="title")
            yield Label("Clinician ID")
            yield Input(id="c-id", placeholder="e.g. ot-sam")
            yield Label("Name (to add one)")
            yield Input(id="c-name", placeholder="e.g. Sam Example, OT")
            yield Label("Passphrase (to add one or reset it; at least 8 characters)")
            yield Input(id="c-passphrase", password=True)
            yield Label("Passphrase again")
            yield Input(id="c-repeat", password=True)
            with Horizontal(classes="row"):
                yield Switch(False, id="c-admin")
                yield Label("Admin: may add, disable and reset clinicians")
            with Horizontal(classes="buttons"):
                yield Button("Add clinician", id="c-add", variant="primary")
                yield Button("Reset passphrase", id="c-reset")
            with Horizontal(classes="buttons"):
                yield Button("Unlock", id="c-unlock")
                yield Button("Disable", id="c-disable", variant="warning")
                yield Button("Enable", id="c-enable")
            yield Static(id="c-status", classes="error")

    def on_mount(self) -> None:
        self.query_one("#clinicians-table", DataTable).add_columns("ID", "Name", "State", "Admin")
        self.reload()

    def reload(self, select: str | None = None) -> None:
        """List the clinicians, the cursor on `select` (the one just changed) if given."""
        from db.accounts import accounts

        table = self.query_one("#clinicians-table", DataTable)
        table.clear()
        for account in accounts(self.handle.engine):
            table.add_row(
                plain(account.identifier),
                plain(as_typed(account.name)),
                account.state,
                "admin" if account.is_admin else "—",
                key=account.identifier,
            )
        if select is not None:
            table.move_cursor(row=table.get_row_index(select))

    def on_data_table_row_highlighted(self, event: DataTable.RowHighlighted) -> None:
        """The highlighted clinician is the one Unlock, Disable, Enable and Reset act on."""
        if event.row_key.value is not None:
            self.query_one("#c-id", Input).value = as_typed(event.row_key.value)

    def on_button_pressed(self, event: Button.Pressed) -> None:
        actions = {
            "c-add": self.add,
            "c-reset": self.reset,
            "c-unlock": self.unlock,
            "c-disable": lambda: self.set_disabled(True),
            "c-enable": lambda: self.set_disabled(False),
        }
        if event.button.id in actions:
            actions[event.button.id]()

    def _identifier(self) -> str:
        return self.query_one("#c-id", Input).value.strip()

    def _new_passphrase(self) -> str | None:
        """The passphrase typed twice, or None with the problem said."""
        from db.passphrase import check_new_passphrase

        typed = [self.query_one(field, Input).value for field in PASSPHRASE_FIELDS]
        problem = check_new_passphrase(*typed)
        if problem:
            self._status(f"Passphrase: {problem}.")
            return None
        return typed[0]

    def _status(self, text: str) -> None:
        self.query_one("#c-status", Static).update(plain(text))

    def _written(self, identifier: str, change, done: str) -> None:
        """Make the change with the admin's key; say what was done, or the record's one line why not."""
        from db.errors import RecordError

        if not identifier:
            self._status("Clinician ID: choose one in the list, or type a new one.")
            return
        try:
            change()
        except RecordError as error:
            self._status(sentence(str(error)))
            return
        for field in PASSPHRASE_FIELDS:
            self.query_one(field, Input).value = ""
        self.reload(select=identifier)
        self._status(done)

    def add(self) -> None:
        from db.accounts import add_account

        identifier, name = self._identifier(), self.query_one("#c-name", Input).value.strip()
        passphrase = self._new_passphrase()
        if passphrase is None:
            return
        admin = self.query_one("#c-admin", Switch).value
        self._written(
            identifier,
            lambda: add_account(self.handle.engine, self.handle.signer, identifier, name, passphrase, admin),
            f"Added clinician {as_typed(identifier)}{' (admin)' if admin else ''}: they log in with the passphrase "
            "set here.",
        )

    def reset(self) -> None:
        from db.accounts import reset_passphrase

        identifier = self._identifier()
        passphrase = self._new_passphrase()
        if passphrase is None:
            return
        self._written(
            identifier,
            lambda: reset_passphrase(self.handle.engine, self.handle.signer, identifier, passphrase),
            f"New passphrase set for {as_typed(identifier)}; the account is unlocked.",
        )

    def unlock(self) -> None:
        from db.accounts import unlock

        identifier = self._identifier()
        self._written(
            identifier,
            lambda: unlock(self.handle.engine, self.handle.signer, identifier),
            f"Unlocked {as_typed(identifier)}.",
        )

    def set_disabled(self, disabled: bool) -> None:
        from db.accounts import set_disabled

        identifier = self._identifier()
        self._written(
            identifier,
            lambda: set_disabled(self.handle.engine, self.handle.signer, identifier, disabled),
            f"{'Disabled' if disabled else 'Enabled'} {as_typed(identifier)}.",
        )
