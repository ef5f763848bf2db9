"""A shared check of the tests: a bad engine definition is rejected with an error that names
the file and the key (importable: tests/ is on pytest's path)."""

import pytest

from fpem.definition import EngineDefinitionError, engine_from_dict


def assert_edit_rejected(d: dict, section: str, keys, edit, key: str) -> None:
    """Apply ``edit`` to ``d[section]`` (an engine as :meth:`Engine.to_dict`), drop the
    ``[assumptions]`` entries of the ``keys`` it removed, and check that loading it as
    ``bad.toml`` raises an :class:`EngineDefinitionError` naming the file and ``key``."""
    edit(d[section])
    for k in keys:
        if k not in d[section]:
            d["assumptions"].pop(f"{section}.{k}")
    with pytest.raises(EngineDefinitionError, match=key.replace(".", r"\.")) as err:
        engine_from_dict(d, source="bad.toml")
    assert "bad.toml" in str(err.value)
