"""Every TOML file we write reads back as written: any string, any key; a rewritten parameter
file keeps its base file's comments."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import pytest

from rrsea_bench.config import from_table, to_toml
from rrsea_bench.model.params import ActuatorParams, file_table, load_params

NASTY = ['line one\nline two', 'quotes " and \\ backslash', "non-ASCII: φ = 10°, ±5 %, 日本",
         "trailing space ", "tab\tseparated", "'single' and \"\"\"triple\"\"\""]


@pytest.mark.parametrize("text", NASTY)
def test_a_parameter_file_with_any_string_round_trips(tmp_path: Path, text: str) -> None:
    params = dataclasses.replace(load_params("medium"), description=text)
    table = file_table(params, name=text, description=text)
    written = to_toml(table)
    back = from_table(ActuatorParams, tomllib.loads(written), "written.toml")
    assert back.name == text and back.description == text
    assert back.spring == params.spring and back.controller == params.controller and back.sim == params.sim


def test_non_ascii_and_dotted_keys_are_quoted_as_toml_requires() -> None:
    table = {"ünï code": {"a.b": 1.5, "x y": [1, 2]}, "plain": True}
    assert tomllib.loads(to_toml(table)) == table


def test_a_rewritten_file_keeps_the_comments_of_the_file_it_was_made_from() -> None:
    params = load_params("low")
    base = Path(params.source).read_text()
    tuned = dataclasses.replace(params, controller=dataclasses.replace(params.controller, kpt=2.0))
    table = file_table(tuned, name="unit7", description="unit 7, tuned")
    written = to_toml(table, base)
    assert "k_s, Table I: 20 kN/m" in written          # a comment on a key both share
    assert "kpt = 2.0" in written and "kpt = 1.5" not in written
    assert "[configurations" not in written            # what the new file no longer has is gone
    back = from_table(ActuatorParams, tomllib.loads(written), "written.toml")
    assert back.spring.offset_deg == 20.0 and back.controller.kpt == 2.0 and back.name == "unit7"


def test_what_toml_cannot_hold_is_an_error_not_a_repr() -> None:
    with pytest.raises(TypeError, match="cannot write object"):
        to_toml({"x": object()})
