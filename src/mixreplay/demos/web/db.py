"""The collection database: SQLAlchemy Core tables, Alembic migrations, parameterised queries.

SQLite by default (a file, nothing to install), PostgreSQL by URL. The schema lives in
`migrations/versions/` and is applied with Alembic at start (`migrate`); `TABLES`
below mirrors it for building queries (a test checks the two agree). Episode arrays
are stored as raw little-endian float32/bool bytes next to the key codes that made
them; nothing is pickled.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import sqlalchemy as sa

METADATA = sa.MetaData()

operators = sa.Table(
    "operators", METADATA,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("name", sa.String(64), nullable=False, unique=True),
    sa.Column("token_sha256", sa.String(64), nullable=False, unique=True),
    sa.Column("sequence_seed", sa.BigInteger, nullable=False),
    sa.Column("next_layout_index", sa.Integer, nullable=False, server_default="0"),
    sa.Column("consent", sa.Text, nullable=False),
    sa.Column("created_at", sa.Float, nullable=False),
)

episodes = sa.Table(
    "episodes", METADATA,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("operator_id", sa.Integer, sa.ForeignKey("operators.id"), nullable=False,
              index=True),
    sa.Column("layout_index", sa.Integer, nullable=False),
    sa.Column("layout_seed", sa.BigInteger, nullable=False),
    # open -> finished -> (discarded); open -> abandoned when a second open episode of
    # one operator is found (only concurrent starts leave one)
    sa.Column("status", sa.String(16), nullable=False, index=True),
    sa.Column("params_digest", sa.String(64), nullable=False),
    sa.Column("fps", sa.Float, nullable=False),
    sa.Column("started_at", sa.Float, nullable=False),
    sa.Column("finished_at", sa.Float, nullable=True),
    sa.Column("steps", sa.Integer, nullable=True),
    sa.Column("success", sa.Boolean, nullable=True),
    # comma-separated key codes, one per step (of an open episode: those accepted so far)
    sa.Column("keys", sa.Text, nullable=True),
    sa.Column("obs", sa.LargeBinary, nullable=True),  # (T+1, obs_dim) float32
    sa.Column("actions", sa.LargeBinary, nullable=True),  # (T, 5) float32
    sa.Column("rewards", sa.LargeBinary, nullable=True),  # (T,) float32
    sa.Column("terminations", sa.LargeBinary, nullable=True),  # (T,) bool
    sa.Column("truncations", sa.LargeBinary, nullable=True),  # (T,) bool
    # bumped by every change of an open episode: updates are conditional on it
    sa.Column("revision", sa.Integer, nullable=False, server_default="0"),
    sa.Column("first_batch_at", sa.Float, nullable=True),  # the game clock's time
)

TABLES = (operators, episodes)
MIGRATIONS = Path(__file__).with_name("migrations")


def normalise_url(url: str) -> str:
    """SQLAlchemy URL of `url`: a bare path means a SQLite file; postgresql:// uses psycopg 3."""
    if "://" not in url:
        return f"sqlite:///{Path(url).resolve()}"
    if url.startswith("postgresql://") or url.startswith("postgres://"):
        return "postgresql+psycopg://" + url.split("://", 1)[1]
    return url


def make_engine(url: str) -> sa.Engine:
    """An engine for `url`; SQLite gets foreign keys on and a busy timeout."""
    url = normalise_url(url)
    if url.startswith("sqlite"):
        engine = sa.create_engine(url, connect_args={"timeout": 30})

        @sa.event.listens_for(engine, "connect")
        def _pragmas(dbapi_conn, _record):  # noqa: ANN001
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA foreign_keys=ON")
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA synchronous=FULL")
            cur.close()

        return engine
    return sa.create_engine(url, pool_pre_ping=True)


def alembic_config(engine: sa.Engine):
    """An Alembic Config pointing at the packaged migrations and this engine."""
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    cfg.attributes["engine"] = engine
    return cfg


def migrate(engine: sa.Engine, revision: str = "head") -> None:
    """Bring the schema to `revision` (default: the newest)."""
    from alembic import command

    command.upgrade(alembic_config(engine), revision)


def current_revision(engine: sa.Engine) -> str | None:
    """The schema revision the database is at (None: never migrated)."""
    from alembic.runtime.migration import MigrationContext

    with engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


def to_blob(a: np.ndarray, dtype) -> bytes:
    """Raw little-endian bytes of `a` as `dtype`."""
    return np.ascontiguousarray(a, dtype=np.dtype(dtype).newbyteorder("<")).tobytes()


def from_blob(b: bytes, dtype, shape: tuple[int, ...]) -> np.ndarray:
    """Inverse of `to_blob`."""
    return np.frombuffer(b, dtype=np.dtype(dtype).newbyteorder("<")).reshape(shape).astype(dtype)
