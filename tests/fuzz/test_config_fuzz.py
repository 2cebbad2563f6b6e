"""Fuzzing the config loader: hostile TOML files and ``ALICE_*`` variables.

``load_settings`` must either return settings or raise an ``AliceError`` whose message names
the source; any other exception (RecursionError, ValueError, MemoryError, ...) is a bug. The
TOML is made from the real settings' own field paths, so most inputs reach validation, and
from mutations of the shipped example ``deploy/alice.toml``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import BaseModel

from alice.config import read_toml, validate
from alice.errors import AliceError, ConfigError
from alice.service.settings import AliceSettings, load_settings

EXAMPLE = Path(__file__).resolve().parents[2] / "deploy" / "alice.toml"
SLOW_OK = [HealthCheck.too_slow, HealthCheck.function_scoped_fixture]


def field_paths(model: type[BaseModel], prefix: tuple[str, ...] = ()) -> Iterator[tuple[str, ...]]:
    """Every settings key as a path of table names and a key, from the models themselves."""
    for name, info in model.model_fields.items():
        sub = info.annotation
        if isinstance(sub, type) and issubclass(sub, BaseModel):
            yield from field_paths(sub, (*prefix, name))
        else:
            yield (*prefix, name)


PATHS = sorted(field_paths(AliceSettings))
TOML_VALUES = [
    "nan", "inf", "-inf", "+nan", "0", "-1", "1e308", "-0.0", "1.5", "true", '"sim"', '""',
    '"\\u0000"', '"/dev/\\u0000x"', "9" * 5000, "0x7fffffffffffffff", "1979-05-27T07:32:00Z",
    "[]", "[1, 2]", "[nan, inf]", '["a", 1]', "{}", "{ a = 1 }", "[" * 3000 + "]" * 3000,
    '"' + "x" * 10_000 + '"', "'literal'", '"""multi\nline"""', "07:32:00", "1979-05-27",
]  # fmt: skip


def toml_line(path: tuple[str, ...], value: str) -> str:
    table, key = path[:-1], path[-1]
    return (f"[{'.'.join(table)}]\n" if table else "") + f"{key} = {value}\n"


toml_docs = st.lists(
    st.tuples(st.sampled_from(PATHS), st.sampled_from(TOML_VALUES)).map(lambda pv: toml_line(*pv)),
    min_size=1,
    max_size=6,
).map("".join)


def mutate(text: bytes, cuts: list[tuple[int, int, bytes]]) -> bytes:
    out = bytearray(text)
    for position, length, insert in cuts:
        at = position % (len(out) + 1)
        out[at : at + length] = insert
    return bytes(out)


def assert_loads_or_names_the_problem(path: Path, environ: dict[str, str]) -> None:
    try:
        loaded = load_settings(path, environ)
    except AliceError as exc:
        message = str(exc)
        assert message.strip(), "an error must say what is wrong"
        named = str(path) in message or any(k in message for k in environ)
        assert named or message.startswith("settings:"), message
        return
    assert isinstance(loaded, AliceSettings)
    assert_all_finite(loaded)


def assert_all_finite(model: BaseModel) -> None:
    for name in type(model).model_fields:
        value = getattr(model, name)
        if isinstance(value, BaseModel):
            assert_all_finite(value)
        values = value if isinstance(value, tuple | list) else (value,)
        for item in values:
            assert not (isinstance(item, float) and not math.isfinite(item)), (name, value)
            assert not (isinstance(item, str | os.PathLike) and "\x00" in str(item)), name


@settings(max_examples=250, deadline=None, derandomize=True, suppress_health_check=SLOW_OK)
@given(toml_docs)
def test_generated_toml_loads_or_fails_with_a_config_error(tmp_path: Path, doc: str) -> None:
    path = tmp_path / "alice.toml"
    path.write_text(doc, encoding="utf-8")
    assert_loads_or_names_the_problem(path, {})


@settings(max_examples=200, deadline=None, derandomize=True, suppress_health_check=SLOW_OK)
@given(
    st.lists(
        st.tuples(st.integers(0, 10_000), st.integers(0, 40), st.binary(max_size=12)),
        min_size=1,
        max_size=8,
    )
)
def test_mutated_example_config_loads_or_fails_with_a_config_error(
    tmp_path: Path, cuts: list[tuple[int, int, bytes]]
) -> None:
    path = tmp_path / "alice.toml"
    path.write_bytes(mutate(EXAMPLE.read_bytes(), cuts))
    assert_loads_or_names_the_problem(path, {})


env_keys = st.sampled_from(PATHS).map(lambda p: "ALICE_" + "__".join(p).upper())
env_values = st.one_of(
    st.sampled_from(["nan", "inf", "-inf", "", " ", "1e999", "9" * 5000, "true", "null", "[]"]),
    st.text(max_size=20).filter(lambda s: "\x00" not in s),  # the OS forbids NUL in env
)


@settings(max_examples=200, deadline=None, derandomize=True, suppress_health_check=SLOW_OK)
@given(st.dictionaries(env_keys, env_values, min_size=1, max_size=5))
def test_hostile_environment_loads_or_fails_with_a_config_error(
    tmp_path: Path, environ: dict[str, str]
) -> None:
    path = tmp_path / "alice.toml"
    path.write_text("", encoding="utf-8")
    assert_loads_or_names_the_problem(path, environ)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        # regressions: each escaped read_toml / validate as a non-AliceError, or was accepted
        ("a = " + "[" * 5000 + "]" * 5000, "nests arrays or tables too deeply"),
        ("[sim]\nseed = " + "9" * 5000, "more than 4300 digits"),
        ("[sim]\nspeed_px = [nan, 6.0]", "sim.speed_px.0: must be a finite number (got nan)"),
        ("[sim]\nspeed_px = [6.0, -inf]", "sim.speed_px.1: must be a finite number (got -inf)"),
        ('[api]\ntoken_file = "/run/\\u0000t"', "api.token_file: contains a NUL character"),
        ('[vision]\ntemplate_file = "t\\u0000.png"', "vision.template_file: contains a NUL"),
        ('[store]\ndirectory = "\\u0000"', "store.directory: contains a NUL character"),
        ("[telemetry.zenoh]\npassword_file = '" + "x" * 5000 + "'", "cannot be checked"),
    ],
)
def test_values_that_crashed_or_slipped_through_are_config_errors(
    tmp_path: Path, text: str, message: str
) -> None:
    path = tmp_path / "alice.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_settings(path, {})
    assert message in str(info.value) and str(path) in str(info.value)


def test_non_finite_numbers_spelled_as_strings_are_refused_too() -> None:
    # environment values arrive as strings; pydantic turns "nan" into a float NaN
    with pytest.raises(ConfigError, match=r"env: sim\.speed_px\.0: must be a finite number"):
        validate(AliceSettings, {"sim": {"speed_px": ["nan", "1"]}}, "env")
    assert validate(AliceSettings, {"sim": {"speed_px": ["2", "1"]}}).sim.speed_px == (2.0, 1.0)


def test_a_config_that_is_not_utf8_or_not_a_file_is_an_input_error(tmp_path: Path) -> None:
    (tmp_path / "latin1.toml").write_bytes(b"name = '\xe9'\n")
    for path in (tmp_path / "latin1.toml", tmp_path):
        with pytest.raises(AliceError, match="cannot be read"):
            read_toml(path)
