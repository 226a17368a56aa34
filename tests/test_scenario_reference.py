"""docs/scenario.md is the schema's own reference: generated from it, and up to date (issue 11)."""

from __future__ import annotations

from ffsm.control import CONTROLLERS
from ffsm.scenario.reference import DOC, reference
from ffsm.scenario.schema import Scenario, Strict


def test_the_reference_is_up_to_date():
    assert DOC.read_text(encoding="utf-8") == reference(), (
        "docs/scenario.md is stale: run `python3 -m ffsm.scenario.reference --write`")


def _tables(cls, seen=None):
    from ffsm.scenario.reference import _is_table, _models_in

    seen = set() if seen is None else seen
    if cls in seen:
        return seen
    seen.add(cls)
    for f in cls.model_fields.values():
        if _is_table(f.annotation):
            for m in _models_in(f.annotation):
                _tables(m, seen)
    return seen


def test_every_key_has_a_meaning_and_every_table_a_section():
    text = reference()
    tables = _tables(Scenario)
    assert all(issubclass(t, Strict) for t in tables) and len(tables) >= 20
    for cls in tables:
        for name, f in cls.model_fields.items():
            assert f.description, f"{cls.__name__}.{name} has no docstring: docs/scenario.md would say nothing"
            assert f"| `{name}` |" in text
    for section in ("`plant.random`", "`sensors`", '`trajectory` with `kind = "point_to_point"`',
                    "`controllers.NAME`", "`timing`", "`sweep.momentum`"):
        assert f"### {section}" in text, section
    for name, cls in CONTROLLERS.items():
        assert f"### `{name}`" in text
        for g in cls.gains:
            assert f"`{g.name}` = {float(g.default)!r}" in text
    for common in ("`lam` = 30.0", "`null_damping` = 0.0", "`sigma_ratio` = 0.001", "`damping` = 0.05"):
        assert common in text
