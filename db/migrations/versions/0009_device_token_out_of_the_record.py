"""Home: the device token moved out of the record, into a file of its owner's alone beside it

Whoever holds the token pulls the patient's prescriptions and pushes sessions in their name; in
`clinic_link.device_token` every backup and copy of the record carried it, readable by anyone
who could read the file. The token is written to its file first (db/device_token.py: 0600,
written whole), then the column is emptied (in SQLite with secure_delete, so that the old bytes
are zeroed, not left in the page for a backup to copy): a migration stopped between the two
leaves the token in both, and the next open does it again.

Revision ID: 0009
Revises: 0008
"""

import sqlalchemy as sa
from alembic import op

from db.device_token import load_token, save_token

revision = "0009"
down_revision = "0008"
branch_labels = None
depends_on = None


def upgrade() -> None:
    bind = op.get_bind()
    token = bind.execute(sa.text("SELECT device_token FROM clinic_link WHERE device_token <> ''")).scalar()
    if token is not None:
        save_token(bind.engine.url, token)
        if bind.dialect.name == "sqlite":  # the old value zeroed in the file, not left in its page's free space
            op.execute("PRAGMA secure_delete = ON")
        op.execute("UPDATE clinic_link SET device_token = ''")
        if bind.dialect.name == "sqlite":
            op.execute("PRAGMA secure_delete = OFF")  # SQLite's default again for the rest of this connection


def downgrade() -> None:
    bind = op.get_bind()
    token = load_token(bind.engine.url)
    if token is not None:
        bind.execute(sa.text("UPDATE clinic_link SET device_token = :token"), {"token": token})
