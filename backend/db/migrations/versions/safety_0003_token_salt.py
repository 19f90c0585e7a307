"""Per-user token salt (login tokens of a deleted user never match a later user under the same
id); the token signing key leaves the database.

The key itself is moved by the server at start-up (``backend.api.app.ensure_secret_key``): it
writes the legacy ``server_secrets`` row to ``data_dir/secret_key`` (mode 0600) and deletes the
row; the database knows nothing of the data directory, so this revision only adds the salt.
Existing users get a random salt each: their login tokens issued before the upgrade are refused
(they sign in once more).

Revision ID: safety_0003
Revises: 0002
Create Date: 2026-12-18
"""

from __future__ import annotations

import secrets
from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "safety_0003"
down_revision: str | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("users") as batch:
        batch.add_column(sa.Column("token_salt", sa.String(32), nullable=True))
    users = sa.table("users", sa.column("id", sa.Integer()), sa.column("token_salt", sa.String(32)))
    conn = op.get_bind()
    for (uid,) in conn.execute(sa.select(users.c.id)).all():
        conn.execute(users.update().where(users.c.id == uid).values(token_salt=secrets.token_hex(8)))


def downgrade() -> None:
    with op.batch_alter_table("users") as batch:
        batch.drop_column("token_salt")
