import pytest

from haptic.config import RigConfig, dump_toml, find_config, load_config, parse_config
from haptic.errors import ConfigError


def test_defaults_when_no_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("HAPTIC_CONFIG", raising=False)
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg"))
    cfg = load_config()
    assert cfg.path is None
    assert cfg.servos.ids == (1, 2)
    assert cfg.origins["servos.left_id"] == "default"
    assert not cfg.is_configured


def test_lookup_order(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg"))
    user = tmp_path / "xdg" / "haptic" / "haptic.toml"
    user.parent.mkdir(parents=True)
    user.write_text("[servos]\nleft_id = 5\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("HAPTIC_CONFIG", raising=False)
    assert find_config() == user
    local = tmp_path / "haptic.toml"
    local.write_text("[servos]\nleft_id = 6\n")
    assert find_config() == local
    env = tmp_path / "env.toml"
    env.write_text("[servos]\nleft_id = 7\n")
    monkeypatch.setenv("HAPTIC_CONFIG", str(env))
    assert load_config().servos.left_id == 7
    explicit = tmp_path / "x.toml"
    explicit.write_text("[servos]\nleft_id = 8\n")
    cfg = load_config(explicit)
    assert cfg.servos.left_id == 8
    assert cfg.origins["servos.left_id"] == str(explicit)
    assert cfg.origins["servos.right_id"] == "default"


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("[servos]\nbaud = 1\n", "unknown key servos.baud"),
        ("[servo]\n", "unknown key servo"),
        ("[servos]\nleft_id = 'one'\n", "servos.left_id = 'one' has the wrong type"),
        ("[servos]\nleft_id = 300\n", "out of range"),
        ("[servos]\nbaudrate = 12345\n", "not allowed"),
        ("[servos]\nleft_id = 2\n", "both 2"),
        ("[ep]\npwm_min = 0.5\npwm_max = 0.4\n", "must be below"),
        ("[adc.left]\ncounts_a = 5\ncounts_b = 5\n", "are equal"),
        ("[adc]\nleft = 3\n", "must be a table"),
        ("servos = [", "not valid TOML"),
    ],
)
def test_errors_name_file_and_key(tmp_path, text, fragment):
    p = tmp_path / "rig.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_config(p)
    assert str(p) in str(exc.value)
    assert fragment in str(exc.value)


def test_missing_explicit_file(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "nope.toml")


def test_dump_roundtrip():
    cfg = parse_config("[servos]\nport = '/dev/ttyUSB0'\n[adc.right]\ndeg_b = 45.5\n")
    again = parse_config(dump_toml(cfg))
    assert again == cfg
    assert RigConfig() == parse_config(dump_toml(RigConfig()))
