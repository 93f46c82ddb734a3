"""The editor's number fields (gaussedit/ui/fields.py): typed text read exactly, or refused in one line."""

from __future__ import annotations

import pytest

@pytest.mark.parametrize("field, text, value", [
    ({"label": "Center Y"}, "-0.25", -0.25),
    ({"label": "Center Y"}, "  -0.05 ", -0.05),
    ({"label": "Rotate X (deg)", "minimum": -180.0, "maximum": 180.0}, "12.5", 12.5),
    ({"label": "Center X"}, "1e9", 1e9),
    ({"label": "Center X"}, "-0.", -0.0),
    ({"label": "Rotate X (deg)", "minimum": -180.0, "maximum": 180.0}, "-180", -180.0),
    ({"label": "Iterations", "integer": True, "minimum": 1}, "1200", 1200),
])  # fmt: skip
def test_a_number_field_reads_what_was_typed_exactly(field, text, value):
    from gaussedit.ui.fields import NumberField

    parsed = NumberField(**field).parse(text)
    assert parsed == value and type(parsed) is type(value)


@pytest.mark.parametrize("field, text, message", [
    ({"label": "Half size X", "minimum": 0.0, "above_minimum": True}, "-1",
     "Half size X: -1 is at or below 0; type a number above 0"),
    ({"label": "Half size X", "minimum": 0.0, "above_minimum": True}, "0", "Half size X: 0 is at or below 0"),
    ({"label": "Rotate Z (deg)", "minimum": -180.0, "maximum": 180.0}, "500",
     "Rotate Z (deg): 500 is above 180; type a number from -180 to 180"),
    ({"label": "Center X"}, "", "Center X is empty: type a number"),
    ({"label": "Center X"}, "-", "Center X: '-' is not a number"),
    ({"label": "Center X"}, "abc", "Center X: 'abc' is not a number"),
    ({"label": "Center X"}, "nan", "Center X: 'nan' is not a finite number"),
    ({"label": "Center X"}, "1e999", "Center X: '1e999' is not a finite number"),
    ({"label": "Iterations", "integer": True, "minimum": 1}, "12.5", "Iterations: '12.5' is not a whole number"),
    ({"label": "Iterations", "integer": True, "minimum": 1}, "0",
     "Iterations: 0 is below 1; type a whole number of at least 1"),
])  # fmt: skip
def test_a_number_field_refuses_with_a_line_naming_it(field, text, message):
    from gaussedit.errors import GaussEditError
    from gaussedit.ui.fields import NumberField

    with pytest.raises(GaussEditError) as caught:
        NumberField(**field).parse(text)
    assert str(caught.value).startswith(message) and "\n" not in str(caught.value)


def test_numbers_are_shown_short_and_read_back_the_same():
    from gaussedit.ui.fields import NumberField, format_number

    assert [format_number(v) for v in (0.5375, -0.25, 1e9, -0.0, 0.1 + 0.2, 1200)] == [
        "0.5375", "-0.25", "1e+09", "0", "0.3", "1200"]  # fmt: skip
    for v in (0.5375, -0.25, 1e9, 123.456):
        assert NumberField("x").parse(format_number(v)) == v
