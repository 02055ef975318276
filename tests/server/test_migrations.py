"""Migrations: head equals the models; down to base and up again works (SQLite and Postgres)."""
from __future__ import annotations

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import inspect

from crossview.server.store.db import downgrade, make_engine, upgrade
from crossview.server.store.models import Base


def differences(url: str) -> list:
    engine = make_engine(url)
    try:
        with engine.connect() as connection:
            context = MigrationContext.configure(connection, opts={"compare_type": True})
            return compare_metadata(context, Base.metadata)
    finally:
        engine.dispose()


def table_names(url: str) -> set[str]:
    engine = make_engine(url)
    try:
        return set(inspect(engine).get_table_names())
    finally:
        engine.dispose()


@pytest.mark.empty_database
def test_upgrade_head_on_an_empty_database_matches_the_models(database_url):
    assert table_names(database_url) == set()
    upgrade(database_url)
    assert differences(database_url) == []
    assert set(Base.metadata.tables) | {"alembic_version"} == table_names(database_url)


@pytest.mark.empty_database
def test_downgrade_to_base_then_upgrade_again(database_url):
    upgrade(database_url)
    downgrade(database_url, "base")
    assert table_names(database_url) <= {"alembic_version"}
    upgrade(database_url)
    assert differences(database_url) == []


def test_the_models_name_every_constraint():
    for table in Base.metadata.tables.values():
        for constraint in table.constraints:
            assert constraint.name, f"{table.name}: unnamed {type(constraint).__name__}"
        for index in table.indexes:
            assert index.name, f"{table.name}: unnamed index"
