"""The plan file: round trip, and refusal of truncated, corrupted or edited files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from planner import planfile
from planner.errors import DataError


def test_round_trip(turn_plan, turn_plan_file):
    doc = planfile.load(turn_plan_file)
    assert doc["schema_version"] == planfile.SCHEMA_VERSION
    assert doc["summary"] == json.loads(json.dumps(doc["summary"]))
    np.testing.assert_allclose(doc["samples"]["q"], turn_plan.doc["samples"]["q"], rtol=0, atol=0)
    assert doc["fingerprint"] == turn_plan.doc["fingerprint"]
    assert len(doc["sha256"]) == 64


def test_truncated_file_is_refused(turn_plan_file, tmp_path):
    text = turn_plan_file.read_text()
    bad = tmp_path / "truncated.json"
    bad.write_text(text[: len(text) // 2])
    with pytest.raises(DataError, match="truncated or corrupted"):
        planfile.load(bad)


def test_hand_edited_file_is_refused(turn_plan_file, tmp_path):
    doc = json.loads(turn_plan_file.read_text())
    doc["samples"]["q"][10][2] += 0.01
    bad = tmp_path / "edited.json"
    bad.write_text(json.dumps(doc))
    with pytest.raises(DataError, match="SHA-256"):
        planfile.load(bad)


def test_corrupted_byte_is_refused(turn_plan_file, tmp_path):
    raw = bytearray(turn_plan_file.read_bytes())
    i = raw.index(b'"duration_s": ') + len(b'"duration_s": ')
    raw[i] = ord("9") if raw[i] != ord("9") else ord("8")
    bad = tmp_path / "flipped.json"
    bad.write_bytes(bytes(raw))
    with pytest.raises(DataError):
        planfile.load(bad)


def test_wrong_schema_and_missing_fields(turn_plan_file, tmp_path):
    doc = json.loads(turn_plan_file.read_text())
    doc["schema_version"] = 99
    doc["sha256"] = planfile.content_hash(doc)
    bad = tmp_path / "schema.json"
    bad.write_text(json.dumps(doc))
    with pytest.raises(DataError, match="schema_version"):
        planfile.load(bad)
    del doc["samples"]
    bad.write_text(json.dumps(doc))
    with pytest.raises(DataError, match="missing samples"):
        planfile.load(bad)
    with pytest.raises(DataError, match="not found"):
        planfile.load(tmp_path / "nope.json")


def test_fingerprint_names_patient_and_bed(turn_plan):
    from planner.params import Bed, Patient

    assert planfile.fingerprint(Patient(), Bed()) == turn_plan.doc["fingerprint"]
    assert planfile.fingerprint(Patient(mass=80), Bed()) != turn_plan.doc["fingerprint"]


def _rehashed(doc: dict, path):
    """``doc`` saved under ``path`` with a fresh SHA-256 (as a hostile edit would)."""
    doc["sha256"] = planfile.content_hash(doc)
    path.write_text(json.dumps(doc))
    return path


def _t_backwards(d):
    d["samples"]["t"][5] = d["samples"]["t"][3]


def _one_sample(d):
    for k in planfile.SAMPLE_KEYS:
        d["samples"][k] = d["samples"][k][:1]


def _cut(key):
    def f(d):
        d["samples"][key] = d["samples"][key][:-1]
    return f


def _set(path, value):
    def f(d):
        obj = d
        for k in path[:-1]:
            obj = obj[k]
        obj[path[-1]] = value
    return f


@pytest.mark.parametrize("mutate, words", [
    pytest.param(_t_backwards, ["samples.t must increase"], id="time-backwards"),
    pytest.param(_one_sample, ["at least 2"], id="one-sample"),
    pytest.param(_cut("margin"), ["samples.margin has"], id="short-margin"),
    pytest.param(_set(("samples", "t"), 3.0), ["samples.t must be a list"], id="t-scalar"),
    pytest.param(_set(("samples", "q", 4), [0.1, 0.2, 0.3]), ["samples.q[4]"], id="q-row-short"),
    pytest.param(_set(("samples", "q", 4, 1), True), ["samples.q[4]", "True"], id="q-bool"),
    pytest.param(_set(("samples", "t", 2), "0.1"), ["samples.t[2]"], id="t-string"),
    pytest.param(_set(("samples", "tension", 0), {"T1": 1}), ["samples.tension[0]"], id="tension-dict"),
    pytest.param(_set(("samples",), [1, 2]), ["samples must be an object"], id="samples-list"),
    pytest.param(_set(("knots", "t"), [0.0, "x"]), ["knots.t[1]"], id="knot-string"),
    # found by an audit: knots of another shape, length or name were taken without a word
    pytest.param(_set(("knots", "bogus"), [1.0, 2.0]), ["unknown field 'knots.bogus'"],
                 id="knot-unknown"),
    pytest.param(_set(("knots", "p", 3), [0.0, 0.1, 0.2]), ["knots.p[3]", "4 numbers"],
                 id="knot-row-short"),
    pytest.param(_set(("knots", "t"), [0.0, 1.0]), ["knots.", "rows, knots.t 2"],
                 id="knots-lengths"),
    pytest.param(_set(("sheet",), {"a": 1}), ["sheet must be a list"], id="sheet-dict"),
    pytest.param(_set(("mu",), True), ["mu must be"], id="mu-bool"),
    pytest.param(_set(("fingerprint",), 5), ["fingerprint must be a string"], id="fingerprint-int"),
    pytest.param(_set(("summary", "valid"), "yes"), ["summary.valid"], id="valid-string"),
    pytest.param(_set(("task", "angle"), [0.5]), ["task.angle"], id="task-angle-list"),
    pytest.param(_set(("task", "kind"), "fly"), ["task.kind"], id="task-kind"),
    pytest.param(_set(("patient", "mass"), True), ["patient.mass"], id="patient-bool"),
    pytest.param(_set(("patient", "a"), 18.0), ["patient.a", "centimetres"], id="patient-cm"),
    pytest.param(_set(("bed",), [0.6]), ["bed must be an object"], id="bed-list"),
    pytest.param(_set(("schema_version",), True), ["schema_version"], id="schema-bool"),
    pytest.param(_set(("fingerprint",), "0" * 64), ["fingerprint does not match"], id="fingerprint-other"),
    pytest.param(_set(("strategy",), "magic"), ["strategy"], id="strategy-unknown"),
    pytest.param(_set(("mu",), 0.9), ["mu and fos differ"], id="mu-other"),
    pytest.param(_set(("units", "length"), "mm"), ["units"], id="units-mm"),
    pytest.param(_set(("summary", "duration_s"), "long"), ["summary.duration_s"], id="duration-string"),
])
def test_structurally_wrong_plan_is_refused(turn_plan_file, tmp_path, mutate, words):
    doc = json.loads(turn_plan_file.read_text())
    mutate(doc)
    with pytest.raises(DataError) as info:
        planfile.load(_rehashed(doc, tmp_path / "bad.json"))
    for w in words:
        assert w in str(info.value), (w, str(info.value))


def test_check_refuses_a_plan_whose_time_runs_backwards(turn_plan_file, tmp_path, capsys):
    from runtime.cli import main

    doc = json.loads(turn_plan_file.read_text())
    _t_backwards(doc)
    code = main(["check", str(_rehashed(doc, tmp_path / "bad.json"))])
    out, err = capsys.readouterr()
    assert code == 2 and out == "" and "samples.t must increase" in err
    assert len(err.strip().split("\n")) == 1


KILLER = """
import json, sys
from planner import planfile
doc = json.loads(open(sys.argv[1]).read())
for key in ("sha256", "schema_version", "units"):
    doc.pop(key)
texts = []
for i in (1, 2):                  # two complete versions of the plan, as save writes them
    doc["summary"]["rewrite"] = i
    d = planfile._jsonable(doc)
    d["schema_version"], d["units"] = planfile.SCHEMA_VERSION, planfile.UNITS
    d["sha256"] = planfile.content_hash(d)
    texts.append(json.dumps(d, indent=1, sort_keys=True))
print("ready", flush=True)
i = 0
while True:                       # rewrite the plan until killed, as save does
    planfile.write_atomically(sys.argv[2], texts[i % 2], "plan")
    i += 1
"""


def test_a_plan_killed_mid_write_leaves_the_old_file_or_the_new_never_half(turn_plan_file,
                                                                            tmp_path):
    """H6: the process writing a plan is SIGKILLed at random moments (a crash, a power cut
    of the process): the file under the plan's name always loads and verifies, the old
    version or the new one. The kills do land inside writes: each leaves its temporary
    file behind (the atomic write's ``.NAME.*.tmp``, never read by the loader). The child
    prepares two versions first and then only writes, so that most kills land in a write."""
    import random
    import signal
    import subprocess
    import sys
    import time

    target = tmp_path / "plan.json"
    rng = random.Random(7)
    versions = set()
    for _ in range(8):
        child = subprocess.Popen([sys.executable, "-c", KILLER, str(turn_plan_file), str(target)],
                                 stdout=subprocess.PIPE, text=True)
        assert child.stdout is not None and child.stdout.readline().strip() == "ready"
        time.sleep(rng.uniform(0.15, 0.6))
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=10)
        child.stdout.close()
        if target.exists():
            doc = planfile.load(target)          # complete, its hash verified
            versions.add(doc["summary"]["rewrite"])
            assert doc["samples"]["q"].shape == (len(doc["samples"]["t"]), 4)
    assert versions, "no write ever completed before a kill"
    left = list(tmp_path.glob(".plan.json.*.tmp"))
    assert left, "no kill landed inside a write: the test did not test the crash"


def _json_values():
    from hypothesis import strategies as st

    scalars = (st.none() | st.booleans() | st.integers(-10**12, 10**12)
               | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=8))
    return st.recursive(scalars, lambda inner: st.lists(inner, max_size=5)
                        | st.dictionaries(st.text(max_size=6), inner, max_size=5), max_leaves=40)


def test_the_readable_writer_gives_the_same_values_as_json(turn_plan_file):
    """planfile.readable_json is JSON with the same values as json.dumps, for any JSON value
    (property test: nested lists of numbers, of strings that look like its row separator,
    empty containers, dicts in lists), and for a whole plan."""
    from hypothesis import given, settings

    @settings(max_examples=300, deadline=None)
    @given(_json_values())
    def same(value):
        assert json.loads(planfile.readable_json(value)) == value

    same()
    for tricky in ([["a], [b"], [1]], [[1, 2], [3, [4]]], [[], [1]], [[1e-320, -0.0], [2.5]]):
        assert json.loads(planfile.readable_json(tricky)) == tricky
    doc = json.loads(turn_plan_file.read_text())
    assert json.loads(planfile.readable_json(doc)) == doc
    with pytest.raises(ValueError):
        planfile.readable_json([[float("nan"), 1.0]])


def test_a_run_log_given_as_a_plan_is_named_a_run_log(tmp_path):
    """Found by a hostile test: ``cradle execute run.jsonl`` said the plan was "truncated or
    corrupted at line 2"."""
    from planner.errors import DataError

    log = tmp_path / "run.jsonl"
    log.write_text('{"t": 0.01, "p_ref": [0, 0.1, 0, 1.7]}\n{"t": 0.02, "p_ref": [0, 0.1, 0, 1.7]}\n')
    with pytest.raises(DataError, match="is a run log .* not a plan"):
        planfile.load(log)
    torn = tmp_path / "torn.json"
    torn.write_text('{"schema_version": 1,\n "samples": [')
    with pytest.raises(DataError, match="truncated or corrupted at line"):
        planfile.load(torn)


def test_a_toml_file_or_a_plan_with_a_byte_order_mark_is_named(tmp_path, turn_plan_file):
    """Found by a hostile test: a patient's TOML file given as the plan, and a plan saved
    by an editor with a UTF-8 byte-order mark, were both "truncated or corrupted at line 1,
    column 1"."""
    from pathlib import Path

    from planner.errors import DataError

    examples = Path(__file__).resolve().parents[2] / "examples"
    for name in ("patient-adult.toml", "cradle.toml", "schedule_thesis.toml"):
        with pytest.raises(DataError, match="is a TOML file .* not a plan"):
            planfile.load(examples / name)
    bom = tmp_path / "bom.json"
    bom.write_bytes(b"\xef\xbb\xbf" + turn_plan_file.read_bytes())
    with pytest.raises(DataError, match="starts with a byte-order mark"):
        planfile.load(bom)
