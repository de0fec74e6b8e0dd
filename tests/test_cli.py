"""The console entry point: every subcommand has --help, the demo loads the rig, a bad --rig fails loudly."""

from __future__ import annotations

import subprocess
import sys

import pytest

from ambguard.cli import COMMANDS


def _ambguard(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ambguard.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


def test_help_lists_every_subcommand():
    out = _ambguard("--help")
    assert out.returncode == 0
    for name in COMMANDS:
        assert name in out.stdout


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_each_subcommand_has_help(name):
    out = _ambguard(name, "--help")
    assert out.returncode == 0, out.stderr
    assert "usage: ambguard " + name in out.stdout


def test_demo_with_bad_rig_fails_with_the_config_error(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("rig_id: x\nunknown_thing: 1\n")
    out = _ambguard("demo", "--rig", str(bad))
    assert out.returncode == 2
    assert "configuration error" in out.stderr and str(bad) in out.stderr and "unknown_thing" in out.stderr


def test_demo_endpoints_prints_the_rig_and_its_bus_endpoints():
    out = _ambguard("demo", "--endpoints")
    assert out.returncode == 0, out.stderr
    assert "paper-rig" in out.stdout and "ambguard/paper-rig/raw" in out.stdout


def test_demo_runs_end_to_end_and_ends_in_persistent_rub(tmp_path):
    # 28 Hz lies in the bi-stable band and the paper's 3 A / 12 ms shock throws the rotor into rub (§2.3).
    out = _ambguard("demo", "--out", str(tmp_path), "--duration-s", "4", "--shock-at-s", "1.5", timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "accepted (accepted: shock scheduled)" in out.stdout
    assert "PERSISTENT RUB" in out.stdout
    assert (tmp_path / "demo.png").stat().st_size > 10_000
    assert list(tmp_path.glob("recordings/**/*.mcap"))


@pytest.mark.parametrize(("args", "words"), [
    (("sim", "shock", "--speed", "300"), "speed.max_hz"),  # rig YAML: 100 Hz motor limit (paper §2.2)
    (("sim", "shock", "--speed", "28", "--duration-s", "0.5"), "last second"),
    (("sim", "sweep", "--ramp", "0"), "--ramp"),
    (("sim", "sweep", "--top-hz", "200"), "speed.max_hz"),
    (("rig", "--speed-hz", "300"), "speed.max_hz"),
    (("rig", "--pace", "fast"), "--pace"),
])
def test_out_of_range_arguments_fail_with_a_message_naming_them(args, words):
    out = _ambguard(*args)
    assert out.returncode != 0 and words in out.stderr and "Traceback" not in out.stderr, out.stderr


@pytest.mark.parametrize(("args", "words"), [
    (("daq", "--source", "udp", "--udp-bind", "nonsense"), "HOST:PORT"),
    (("daq", "--source", "udp", "--udp-bind", "127.0.0.1:70000"), "outside 1..65535"),
    (("daq", "--source", "replay", "--replay", "/nonexistent.mcap"), "no such recording"),
    (("daq", "--source", "replay"), "--replay FILE"),
    (("info", "/nonexistent.mcap"), "no such file"),
])
def test_daq_and_info_bad_arguments_fail_with_a_message(args, words):
    out = _ambguard(*args)
    assert out.returncode != 0 and words in out.stderr and "Traceback" not in out.stderr, out.stderr
