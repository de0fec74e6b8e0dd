"""The rig file's `monitor:` section: the packaged rig states every setting, a file without it runs the defaults,
a value in the YAML changes what the monitor does, and bad values are one-line errors naming `monitor.<key>`."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import pytest
import yaml
from test_monitor_runs import rig, shock_runs

from ambguard.closed_loop import _Monitor
from monitor import replay_cli
from monitor.core import MonitorCore
from monitor.node import default_stale_s, incident_span_s
from monitor.settings import MonitorSettings
from rigconfig import ConfigError, load_rig, packaged_rig_text, parse_rig, read_yaml
from rigconfig.schema import Monitor

REPO = Path(__file__).resolve().parents[1]
SCHEMA = REPO / "deploy" / "rigs" / "rig.schema.json"


def _rig_file(tmp_path: Path, edit) -> Path:
    data = read_yaml(packaged_rig_text())
    edit(data)
    p = tmp_path / "edited-rig.yaml"
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


def _with_monitor(**values):
    def edit(d):
        d["monitor"].update(values)

    return edit


def test_the_packaged_rig_states_every_monitor_setting_at_its_default():
    stated = read_yaml(packaged_rig_text())["monitor"]
    assert list(stated) == list(Monitor.model_fields)  # every key, in the schema's order
    assert load_rig().monitor == Monitor()
    # The settings are the section plus the detection window, which the rig fixes once (relevitation).
    assert set(MonitorSettings.field_names()) == set(Monitor.model_fields) | {"window_samples"}
    assert MonitorSettings.from_rig(load_rig()).window_samples == load_rig().relevitation.window_samples == 1500


def test_every_monitor_value_of_the_packaged_rig_says_where_it_comes_from():
    lines = packaged_rig_text().split("\nmonitor:\n", 1)[1].splitlines()
    keyed = [ln for ln in lines if ln.startswith("  ") and not ln.lstrip().startswith("#") and ":" in ln]
    assert len(keyed) == len(Monitor.model_fields)
    for ln in keyed:
        assert "#" in ln and ln.split("#", 1)[1].strip(), f"no comment on where the value comes from: {ln!r}"


def test_a_rig_file_without_the_section_or_with_part_of_it_runs_the_defaults(tmp_path):
    def drop(d):
        del d["monitor"]

    bare = load_rig(_rig_file(tmp_path, drop))
    assert bare.monitor == Monitor()
    assert MonitorSettings.from_rig(bare) == MonitorSettings.from_rig(load_rig())

    def partial(d):
        d["monitor"] = {"persistent_cycles": 6}

    some = load_rig(_rig_file(tmp_path, partial))
    assert some.monitor.persistent_cycles == 6
    assert some.monitor.release_s == Monitor().release_s


def test_persistent_cycles_from_the_yaml_delay_the_alarm_by_the_extra_turns():
    # The paper's shock at 28 Hz, phase 0 (tests/test_monitor_runs.py): steady rub follows. PERSISTENT needs
    # persistent_cycles consecutive turns on the clearance circle, so 12 instead of the packaged 4 moves the
    # alarm 8 turns later, 8/28 Hz = 0.286 s, and nothing else.
    run = shock_runs(28.0)[0]
    text = packaged_rig_text()
    assert text.count("  persistent_cycles: 4 ") == 1
    r12 = parse_rig(text.replace("  persistent_cycles: 4 ", "  persistent_cycles: 12"), "persistent-12.yaml")
    assert r12.monitor.persistent_cycles == 12

    def alarms(settings):
        # The packaged rig's model maps (r12 differs only in its monitor section, whose change would otherwise
        # make the core recompute the same rub maps under a new content digest).
        core = MonitorCore(rig(), settings)
        events = [e for f in run.frames for e in core.process(f)]
        return ([e.time_s for e in events if e.kind == "PERSISTENT_CONTACT_ALARM"],
                [e.time_s for e in events if e.kind == "CONTACT_START"])

    (t4,), start4 = alarms(MonitorSettings.from_rig(rig()))
    (t12,), start12 = alarms(MonitorSettings.from_rig(r12))
    assert start4 == start12
    turn_s = 1.0 / run.speed_hz
    assert t12 - t4 == pytest.approx(8 * turn_s, abs=0.25 * turn_s), (t4, t12)
    print(f"\npersistent_cycles 4 -> 12 in the YAML: alarm {t4:.4f} s -> {t12:.4f} s (+{t12 - t4:.4f} s, 8 turns "
          f"= {8 * turn_s:.4f} s)")


def test_every_caller_takes_the_settings_from_the_rig(tmp_path):
    r = load_rig(_rig_file(tmp_path, _with_monitor(persistent_cycles=7, stale_after_s=1.25, incident_pre_s=0.7,
                                                   incident_post_s=4.5)))
    assert replay_cli.make_core(r).s.persistent_cycles == 7   # ambguard monitor --replay, ambguard sim shock --monitor
    assert MonitorCore(r).s.persistent_cycles == 7            # the core's default (the node's make_core)
    assert _Monitor(r).core.s.persistent_cycles == 7          # the closed loop
    assert default_stale_s(r) == 1.25                         # the node's stale-input time
    assert incident_span_s(r) == (0.7, 4.5)                   # the node's incident files ...
    assert incident_span_s(r, 0.2, None) == (0.2, 4.5)        # ... unless the command line says otherwise


@pytest.mark.parametrize(
    ("values", "key", "words"),
    [
        ({"persistence_cycles": 4}, "monitor.persistence_cycles", "unknown key"),
        ({"persistent_cycles": 2.5}, "monitor.persistent_cycles", "expected an integer"),
        ({"persistent_cycles": 0}, "monitor.persistent_cycles", "must be >= 1"),
        ({"release_s": "0.3"}, "monitor.release_s", "expected a number"),
        ({"uv_release_fraction": 1.0}, "monitor.uv_release_fraction", "must be < 1"),
        ({"alert_fraction": 1.0}, "monitor.alert_fraction", "below danger_fraction"),
        ({"zone_fractions": [0.3, 0.5, 0.4]}, "monitor.zone_fractions", "must increase"),
        ({"zone_fractions": [0.3, 0.4]}, "monitor.zone_fractions", "list of 3"),
        ({"keyphasor_low_v": 4.0}, "monitor.keyphasor_low_v", "below keyphasor_high_v"),
        ({"keyphasor_fault_anomalies": 30}, "monitor.keyphasor_fault_anomalies", "keyphasor_fault_window_turns"),
        ({"min_speed_hz": 150.0}, "monitor.min_speed_hz", "below speed.max_hz"),
        ({"incident_post_s": -1.0}, "monitor.incident_post_s", "must be >= 0"),
    ],
)
def test_a_bad_monitor_value_is_one_line_naming_the_file_and_the_key(tmp_path, values, key, words):
    path = _rig_file(tmp_path, _with_monitor(**values))
    with pytest.raises(ConfigError) as err:
        load_rig(path)
    msg = str(err.value)
    assert err.value.key == key, msg
    assert str(path) in msg and words in msg and "\n" not in msg


def test_the_json_schema_refuses_an_unknown_monitor_key_and_accepts_the_packaged_section():
    validator = jsonschema.Draft202012Validator(json.loads(SCHEMA.read_text(encoding="utf-8")))
    data = read_yaml(packaged_rig_text())
    assert not list(validator.iter_errors(data))
    data["monitor"]["persistence_cycles"] = 4
    assert list(validator.iter_errors(data))


def test_overrides_in_code_are_checked_by_the_same_rules_in_one_line():
    for bad, key in (({"persistent_cycles": 0}, "persistent_cycles"), ({"alert_fraction": 1.2}, "alert_fraction"),
                     ({"window_samples": 5}, "window_samples"), ({"no_such_setting": 1}, "no_such_setting")):
        with pytest.raises(ValueError) as err:
            MonitorSettings.from_rig(load_rig(), **bad)
        assert str(err.value).startswith(f"monitor settings: {key}: ") and "\n" not in str(err.value), str(err.value)
    s = MonitorSettings.from_rig(load_rig(), release_s=0.5)
    assert s.release_s == 0.5 and s.replace(release_s=0.7).release_s == 0.7
    with pytest.raises(ValueError, match="monitor settings: danger_fraction"):
        s.replace(danger_fraction=-1.0)
