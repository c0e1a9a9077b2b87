"""Demonstrations collected in the browser: `mixreplay serve` and `mixreplay export-demos`.

`game` holds the server-side game (operators' tokens, episodes in play, replay through
`core.step`), `db` the schema (SQLAlchemy Core, migrated by Alembic), `app` the
Starlette application, `static/` the page (canvas game and a JavaScript port of the
step used only for smooth local display), `export` the Minari export.
"""
