"""The one options check: unknown keys, wrong types and refused values each give one clear error."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from benchmark.options import check_keys, options_from_mapping


@dataclass(frozen=True)
class Demo:
    horizon: int = 8
    weight: float = 1.0
    backend: str = "piqp"
    preview: bool = False
    limit: int | None = None

    def __post_init__(self) -> None:
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")


def test_unknown_keys_are_named_with_the_valid_ones():
    with pytest.raises(ValueError, match=r"unknown demo option\(s\) \['horizn'\]; valid options: horizon, weight"):
        options_from_mapping(Demo, {"horizn": 3}, "demo")
    with pytest.raises(ValueError, match=r"unknown x option\(s\) \['b'\]; valid options: a"):
        check_keys({"a": 1, "b": 2}, ("a",), "x")
    check_keys(None, ("a",), "x")


@pytest.mark.parametrize(("key", "value", "expected"), [
    ("horizon", "8", "int"), ("horizon", 8.5, "int"), ("horizon", True, "int"), ("weight", "1", "float"),
    ("backend", 3, "str"), ("preview", 1, "bool"), ("limit", "none", "int | None"),
])
def test_a_value_of_the_wrong_type_is_named(key, value, expected):
    with pytest.raises(ValueError, match=rf"demo option {key} = .*: expected {expected}"):
        options_from_mapping(Demo, {key: value}, "demo")


def test_values_are_checked_by_the_dataclass_and_good_ones_pass():
    with pytest.raises(ValueError, match="demo options: horizon must be >= 1, got 0"):
        options_from_mapping(Demo, {"horizon": 0}, "demo")
    assert options_from_mapping(Demo, {"weight": 2, "limit": None}, "demo") == Demo(weight=2, limit=None)
    assert options_from_mapping(Demo, None, "demo") == Demo()
