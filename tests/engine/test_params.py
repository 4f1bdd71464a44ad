"""params.toml profiles and typed --set overrides."""

import pytest

from pipeline.errors import MFMError
from pipeline.params import load_params, parse_override

PARAMS = """
seed = 3
threads = 1
lr = 1e-4
epochs = 15
deterministic = true
name = "cnn"
sizes = [1, 2]

[tactile.images]
size = 20

[mfm]
default_profile = "paper"

[profile.smoke]
epochs = 1
tactile.images.size = 8

[profile.paper]
"""


@pytest.fixture
def path(tmp_path):
    p = tmp_path / "params.toml"
    p.write_text(PARAMS)
    return p


def test_profiles_override_base(path):
    assert load_params(path, "paper").values["epochs"] == 15
    smoke = load_params(path, "smoke").values
    assert smoke["epochs"] == 1 and smoke["tactile.images.size"] == 8 and smoke["lr"] == 1e-4
    assert load_params(path).profile == "paper"  # [mfm] default_profile


@pytest.mark.parametrize(
    "text, key, value",
    [
        ("epochs=3", "epochs", 3),
        ("lr=3e-4", "lr", 3e-4),
        ("lr=1", "lr", 1.0),  # an int widens to a float param
        ("deterministic=false", "deterministic", False),
        ('name="mve"', "name", "mve"),
        ("name=mve", "name", "mve"),  # a bare word is a string
        ("name=3", "name", "3"),  # on a string param a number is its text
        ("sizes=[3, 4, 5]", "sizes", [3, 4, 5]),
        ("tactile.images.size=10", "tactile.images.size", 10),
    ],
)
def test_set_is_typed(path, text, key, value):
    p = load_params(path, "smoke", [text])
    assert p.values[key] == value and type(p.values[key]) is type(value)
    assert p.overrides == {key: value}


def test_unknown_key_names_closest(path):
    with pytest.raises(MFMError, match=r"--set epoch: unknown params key; closest known key: "
                                       r"epochs"):
        load_params(path, "smoke", ["epoch=2"])


def test_unknown_profile_key_is_an_error(path):
    path.write_text(PARAMS + "\n[profile.bad]\ntactile.images.sise = 3\n")
    with pytest.raises(MFMError, match=r"\[profile.bad\] sets unknown key 'tactile.images.sise'"
                                       r"; closest known key: tactile.images.size"):
        load_params(path, "bad")


def test_type_mismatch_is_an_error(path):
    with pytest.raises(MFMError, match="epochs expects int, got 'x'"):
        load_params(path, "smoke", ['epochs="x"'])
    with pytest.raises(MFMError, match="deterministic expects bool"):
        load_params(path, "smoke", ["deterministic=1"])


def test_unknown_profile(path):
    with pytest.raises(MFMError, match=r"no \[profile.huge\] table \(profiles: paper, smoke\)"):
        load_params(path, "huge")


def test_parse_override_needs_equals():
    with pytest.raises(MFMError, match="expected key=value"):
        parse_override("epochs")


def test_declared_prefix_selects_table(path):
    p = load_params(path, "smoke")
    assert p.select(["tactile.images"], "s") == {"seed": 3, "threads": 1, "isa": "portable",
                                                 "tactile.images.size": 8}
    with pytest.raises(MFMError, match="stage s declares params key 'tactile.imagez'.*closest "
                                       "known key: tactile.images.size"):
        p.select(["tactile.imagez"], "s")
