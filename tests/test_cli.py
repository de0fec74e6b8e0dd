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


def test_demo_prints_the_rig_and_its_bus_endpoints():
    out = _ambguard("demo")
    assert out.returncode == 0, out.stderr
    assert "paper-rig" in out.stdout and "ambguard/paper-rig/raw" in out.stdout
