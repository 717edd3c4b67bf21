from collections import namedtuple

import pytest

from estimators import SensorLayout


def test_counts_slices_and_muscle_of_each_sensor():
    layout = SensorLayout(("RF", "LB"), (3, 2))
    assert layout.n_sensors == 5 and layout.n_muscles == 2
    assert layout.slices() == (slice(0, 3), slice(3, 5))
    assert layout.sensor_muscle() == (0, 0, 0, 1, 1)
    assert str(layout) == "RF:3, LB:2"


def test_coerce_accepts_foreign_layout_objects_and_mappings():
    Foreign = namedtuple("Foreign", "muscles counts")
    Recording = namedtuple("Recording", "muscles sensor_counts")
    expected = SensorLayout(("RF", "LB"), (10, 10))
    assert SensorLayout.coerce(Foreign(["RF", "LB"], [10, 10])) == expected
    assert SensorLayout.coerce(Recording(("RF", "LB"), (10, 10))) == expected
    assert SensorLayout.coerce({"muscles": ["RF", "LB"], "counts": [10, 10]}) == expected
    assert SensorLayout.coerce({"RF": 10, "LB": 10}) == expected
    assert SensorLayout.coerce(expected) is expected
    assert SensorLayout.coerce(expected.to_dict()) == expected


@pytest.mark.parametrize(
    ("muscles", "counts", "message"),
    [
        (("RF",), (1, 2), "1 muscles but 2"),
        (("RF", "RF"), (2, 2), "unique"),
        (("RF",), (0,), "at least one"),
        ((), (), "at least one"),
    ],
)
def test_invalid_layouts_are_refused(muscles, counts, message):
    with pytest.raises(ValueError, match=message):
        SensorLayout(muscles, counts)


def test_coerce_refuses_objects_without_a_layout():
    with pytest.raises(ValueError, match="cannot read a sensor layout"):
        SensorLayout.coerce(object())
