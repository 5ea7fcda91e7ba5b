"""Every malformed input is a clear error (issue 10, item 5), tested by generation.

For each file kind (patient, bed, limits, scenario, schedule, plan, log) hypothesis mutates a
valid file and hands it to the command that reads it, in-process (``runtime.cli``'s parser
with :func:`planner.commandline.run`, output captured):

* **malformed** mutations, which no reader may accept: a value of the wrong type or nesting
  (a bool, a string, a list or a table where a number goes, and so on), NaN or infinity, a
  value far outside any plausible range (TOML kinds), an unknown key in a closed table, a
  required key removed, a fixed-length vector made shorter or longer. Each must end in
  exit 2 with one line on stderr, before any planning or execution (the command would
  otherwise plan, execute or draw: slow, and exit 0);
* **any** mutations, adding truncated text, deleted optional keys, unknown keys in open
  tables and huge values where a file need not bound them: the reader (the loader itself,
  since a still-valid file would start the real work) either accepts the file or raises a
  :class:`~planner.errors.CradleError`; never another exception.

For each numeric option of the CLI, malformed values (text that is no number, NaN,
infinity, values outside the option's range, fractions for counts, over-long lists) must
be a usage error: exit 2, one line, at the argument layer.

No case may hang: each call runs under a 10 s alarm (``Hang``).
"""

from __future__ import annotations

import copy
import json
import math
import signal
import textwrap
from contextlib import contextmanager

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import runtime.sim.scenario as scenario_module
from planner import planfile
from planner.commandline import floats, run
from planner.errors import CradleError
from planner.params import Bed, Limits, Patient
from runtime.cli import build_parser
from runtime.recorder import read_log
from runtime.schedule import Schedule
from runtime.sim.scenario import Scenario

EXAMPLES = settings(max_examples=1000, deadline=None, derandomize=True,
                    suppress_health_check=list(HealthCheck))
SOME = settings(max_examples=300, deadline=None, derandomize=True,
                suppress_health_check=list(HealthCheck))
OPTION_EXAMPLES = settings(max_examples=200, deadline=None, derandomize=True,
                           suppress_health_check=list(HealthCheck))
"""The numeric options' malformed values: 200 examples draw every class that 1000 drew for
each option (measured: text that is no number, below and above the range, 15 or 16 of the
16 special spellings, fractions for the counts, lists for the list: each 17+ times; the
counts' in-range decimals such as '20.0': once, 2-3 times in 1000), in ~0.3 s instead of
~3-6 s. The file kinds keep 1000: the plan's, the log's and the scenario's mutations are
not exhausted by 1000 (the plan's: 486 distinct (mutation, path) pairs in 1000, 156 in
300), so fewer would try fewer paths."""
PARSER = build_parser()
PLAN_SAMPLES = 12
"""Samples kept of the default turn for the plan kind (small: fast to write and read)."""


class Hang(Exception):
    pass


@contextmanager
def alarm(seconds: float = 10.0):
    def fire(*_):
        raise Hang(f"no answer within {seconds} s")

    old = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def cli(argv, capsys) -> tuple[int, str, str]:
    """``cradle argv`` in-process: (exit code, stdout, stderr)."""
    with alarm():
        try:
            code = run(PARSER, argv)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
    out, err = capsys.readouterr()
    return code, out, err


def assert_clear_error(code, out, err, what):
    assert code == 2, (code, err, what)
    lines = err.strip("\n").split("\n")
    assert len(lines) == 1 and "error" in lines[0] and "internal error" not in lines[0], (err, what)


def assert_loader_answers(load, what):
    """``load()`` accepts the input or raises a CradleError; nothing else, within 10 s."""
    with alarm():
        try:
            load()
        except CradleError:
            pass
        except Hang:
            raise
        except Exception as exc:      # an internal error
            pytest.fail(f"{type(exc).__name__}: {exc} for {what}")


# ---------------------------------------------------------------------- serialisation
def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"


def to_toml(doc: dict) -> str:
    """A TOML text of ``doc``: scalars and inline values first, then ``[tables]`` and
    ``[[arrays of tables]]``."""
    head, tail = [], []
    for k, v in doc.items():
        key = json.dumps(k)
        if isinstance(v, dict):
            tail.append(f"[{key}]\n" + "".join(f"{json.dumps(a)} = {_toml_value(b)}\n"
                                              for a, b in v.items()))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for x in v:
                tail.append(f"[[{key}]]\n" + "".join(f"{json.dumps(a)} = {_toml_value(b)}\n"
                                                    for a, b in x.items()))
        else:
            head.append(f"{key} = {_toml_value(v)}\n")
    return "".join(head) + "\n".join(tail)


def to_jsonl(records: list) -> str:
    return "".join(json.dumps(r) + "\n" for r in records)


def to_plan(doc: dict) -> str:
    doc = dict(doc)
    try:
        doc["sha256"] = planfile.content_hash(doc)   # re-hashed: a hostile edit that loads
    except (TypeError, ValueError):
        pass                                        # NaN: not plain JSON, refused as such
    return json.dumps(doc)


# ---------------------------------------------------------------------- mutations
def _paths(obj, prefix=()):
    """Every path to a node below ``obj`` (keys and indices)."""
    items = obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(obj, list) else ()
    for k, v in items:
        yield (*prefix, k)
        yield from _paths(v, (*prefix, k))


def _get(obj, path):
    for k in path:
        obj = obj[k]
    return obj


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _wrong_types(v) -> list:
    """Values of another type or nesting than ``v``."""
    if _is_number(v):
        return [True, False, str(v), "0.2", [v], {"value": v}, math.nan, math.inf, -math.inf]
    if isinstance(v, bool):
        return [1, "true", [v], {"value": v}]
    if isinstance(v, str):
        return [5, 0.5, True, [v], {"value": v}]
    if v is None:
        return [True, [1.0], {"value": 1.0}]
    if isinstance(v, list):
        return [1.0, "list", True, {"value": 1.0}]
    return [1.0, "table", False, [1.0, 2.0]]


class Case:
    """A mutated file: its ``text``, shown by ``what`` was done (not the whole text)."""

    def __init__(self, text: str, what: str):
        self.text, self.what = text, what

    def __repr__(self) -> str:
        return f"Case({self.what!r})"


class Kind:
    """A file kind: its valid content, how it is written, how the CLI reads it, which
    mutations are malformed for it."""

    name = ""
    required: tuple = ()          # paths whose removal is malformed
    closed: tuple = ("",)         # paths (joined by '.') of tables that refuse unknown keys
    ranged = True                 # numbers are range-checked: a huge value is malformed
    informational: tuple = ()     # top-level keys nobody checks (mutations there: "any" only)

    def __init__(self, base, write, argv, load):
        self.base, self.write, self.argv, self.load = base, write, argv, load
        self.all_paths = list(_paths(base))

    @property
    def paths(self):
        return [p for p in self.all_paths if p[0] not in self.informational]

    def _fixed_vectors(self):
        return [p for p in self.paths if isinstance(_get(self.base, p), list)
                and _get(self.base, p) and all(_is_number(x) for x in _get(self.base, p))]

    def _tables(self):
        out = [()] if "" in self.closed else []
        return out + [p for p in self.paths if isinstance(_get(self.base, p), dict)
                      and ".".join(str(k) for k in p if not isinstance(k, int)) in self.closed]

    def malformed(self):
        """A strategy of (text, description): mutations no reader may accept."""
        kinds = ["type"] + (["remove"] if self.required else []) + (["unknown"] if self._tables()
                                                                    else [])
        kinds += ["length"] if self._fixed_vectors() else []
        kinds += ["huge"] if self.ranged else []

        @st.composite
        def strat(draw):
            doc = copy.deepcopy(self.base)
            how = draw(st.sampled_from(kinds))
            if how == "type":
                path = draw(st.sampled_from(self.paths))
                value = draw(st.sampled_from(_wrong_types(_get(doc, path))))
                _get(doc, path[:-1])[path[-1]] = value
            elif how == "remove":
                path = draw(st.sampled_from(self.required))
                del _get(doc, path[:-1])[path[-1]]
                value = None
            elif how == "unknown":
                path = draw(st.sampled_from(self._tables()))
                key = draw(st.sampled_from(["extra", "weight", "mu_deg", "Speed", "x"]))
                table = _get(doc, path)
                if key in table:
                    key += "_unknown"
                table[key] = draw(st.sampled_from([1.0, "x", [1], {"a": 1}]))
                value = key
            elif how == "length":
                path = draw(st.sampled_from(self._fixed_vectors()))
                vec = _get(doc, path)
                value = vec[:-1] if draw(st.booleans()) else vec + vec[-1:]
                _get(doc, path[:-1])[path[-1]] = value
            else:
                path = draw(st.sampled_from([p for p in self.paths if _is_number(_get(doc, p))]))
                value = draw(st.sampled_from([1e300, -1e300, 1e9, -1e9]))
                _get(doc, path[:-1])[path[-1]] = value
            return Case(self.write(doc), f"{how} {path}: {value!r:.60}")
        return strat()

    def any_mutation(self):
        """A strategy of (text, description): anything, truncation and deletions included."""
        @st.composite
        def strat(draw):
            how = draw(st.sampled_from(["truncate", "delete", "huge", "unknown"]))
            doc = copy.deepcopy(self.base)
            if how == "truncate":
                text = self.write(doc)
                n = draw(st.integers(0, len(text) - 1))
                return Case(text[:n], f"truncated at {n}")
            path = draw(st.sampled_from(self.all_paths))
            parent = _get(doc, path[:-1])
            if how == "delete":
                del parent[path[-1]]
            elif how == "huge":
                parent[path[-1]] = draw(st.sampled_from([1e300, -1e300, -1, 0, 10**30]))
            else:
                target = _get(doc, path)
                if isinstance(target, dict):
                    target["zz_unknown"] = 1
            return Case(self.write(doc), f"{how} {path}")
        return strat()


# ---------------------------------------------------------------------- the valid files
def _params_base(cls) -> dict:
    return cls().to_dict()


SCENARIO = textwrap.dedent(scenario_module.__doc__.split("Example::", 1)[1].strip("\n"))
TICK = {"t": 0.0, "p_ref": [0.0, 0.13, 0.0, 1.7], "p_meas": [0.001, 0.131, 0.0, 1.7],
        "correction": [0.0, 0.0, 0.0, 0.0], "margin_est": 0.3, "halt_reason": None}


@pytest.fixture(scope="module")
def small_plan(turn_plan_file, tmp_path_factory):
    """The default turn cut to its first samples (a valid file: loading checks the schema,
    not the physics), as data and as a file."""
    doc = json.loads(turn_plan_file.read_text())
    for k in planfile.SAMPLE_KEYS:
        doc["samples"][k] = doc["samples"][k][:PLAN_SAMPLES]
    for k in doc["knots"]:
        doc["knots"][k] = doc["knots"][k][:3]
    doc["sha256"] = planfile.content_hash(doc)
    path = tmp_path_factory.mktemp("small") / "plan.json"
    path.write_text(json.dumps(doc))
    planfile.load(path)
    return doc, path


def _kinds(small_plan, tmp) -> dict[str, Kind]:
    import tomllib

    plan_doc, plan_path = small_plan
    out = tmp / "out"
    kinds = {}
    for name, cls, opt in (("patient", Patient, "--patient"), ("bed", Bed, "--bed"),
                           ("limits", Limits, "--limits")):
        k = Kind(_params_base(cls), to_toml, lambda f, opt=opt: ["plan", "turn", opt, f, "-o",
                                                                str(out / "p.json")],
                 lambda f, cls=cls: cls.from_toml(f))
        k.name = name
        kinds[name] = k
    sc = Kind(tomllib.loads(SCENARIO), to_toml,
              lambda f: ["execute", str(plan_path), "--scenario", f, "--json"], Scenario.from_toml)
    sc.closed = ("", "patient", "tracker", "motors", "disturbance")
    sc.name = "scenario"
    kinds["scenario"] = sc
    base = tomllib.loads((__import__("pathlib").Path(__file__).parents[1] / "examples"
                          / "schedule_thesis.toml").read_text())
    sch = Kind(base, to_toml, lambda f: ["schedule", f, "--log-dir", str(out), "--json"],
               Schedule.from_toml)
    sch.closed = ("", "step")
    sch.required = (("step",),)
    sch.name = "schedule"
    kinds["schedule"] = sch
    pl = Kind({k: v for k, v in plan_doc.items() if k != "sha256"}, to_plan,
              lambda f: ["check", f], planfile.load)
    pl.closed = ("", "samples", "task", "patient", "bed", "limits", "units")
    pl.required = tuple((k,) for k in planfile.REQUIRED if k != "sha256") + tuple(
        ("samples", k) for k in planfile.SAMPLE_KEYS)
    pl.ranged = False
    pl.informational = ("summary", "check", "knots")
    pl.name = "plan"
    kinds["plan"] = pl
    lg = Kind([TICK, {**TICK, "t": 0.01}, {**TICK, "t": 0.02, "p_meas": None, "margin_est": None}],
              to_jsonl, lambda f: ["replay", f, "-o", str(out / "r.png")],
              lambda f: read_log(f, ticks=True))
    lg.closed = ()
    lg.required = tuple((i, k) for i in range(3) for k in ("t", "p_ref", "p_meas", "correction",
                                                           "margin_est"))
    lg.ranged = False
    lg.name = "log"
    kinds["log"] = lg
    return kinds


KIND_NAMES = ("patient", "bed", "limits", "scenario", "schedule", "plan", "log")


@pytest.fixture(scope="module")
def kinds(small_plan, tmp_path_factory):
    return _kinds(small_plan, tmp_path_factory.mktemp("kinds"))


@pytest.mark.parametrize("kind", KIND_NAMES)
def test_valid_base_files_are_read(kinds, kind, tmp_path):
    k = kinds[kind]
    f = tmp_path / "f"
    f.write_text(k.write(k.base))
    k.load(str(f))


@pytest.mark.parametrize("kind", KIND_NAMES)
def test_malformed_file_is_a_one_line_error(kinds, kind, tmp_path, capsys):
    k = kinds[kind]
    f = tmp_path / f"input.{'json' if kind == 'plan' else 'jsonl' if kind == 'log' else 'toml'}"

    @EXAMPLES
    @given(k.malformed())
    def prop(case):
        f.write_text(case.text)
        code, out, err = cli(k.argv(str(f)), capsys)
        assert_clear_error(code, out, err, case.what)

    prop()


@pytest.mark.parametrize("kind", KIND_NAMES)
def test_any_mutation_is_answered_by_the_loader(kinds, kind, tmp_path):
    k = kinds[kind]
    f = tmp_path / "input"

    @SOME
    @given(k.any_mutation())
    def prop(case):
        f.write_text(case.text)
        assert_loader_answers(lambda: k.load(str(f)), case.what)

    prop()


# ---------------------------------------------------------------------- numeric options
OPTIONS = {
    # option: (argv before, argv after, low, high, open low, integer)
    "slip-limit --aspect": (["slip-limit", "--mu", "0.2", "--alpha-deg", "40"], [], 1, 20, False, False),
    "slip-limit --mu": (["slip-limit", "--aspect", "2", "--alpha-deg", "40"], [], 0.01, 2, False, False),
    "slip-limit --alpha-deg": (["slip-limit", "--aspect", "2", "--mu", "0.2"], [], 0, 180, True, False),
    "slip-limit --fos": (["slip-limit", "--aspect", "2", "--mu", "0.2", "--alpha-deg", "40"], [],
                         1, 10, False, False),
    "slip-curve --aspect": (["slip-curve", "-o", "{out}/c.png"], [], 1, 20, False, False),
    "slip-curve --fos": (["slip-curve", "-o", "{out}/c.png"], [], 1, 10, False, False),
    "slip-curve --phi-step-deg": (["slip-curve", "-o", "{out}/c.png"], [], 0.1, 89, False, False),
    "slip-curve --mu": (["slip-curve", "-o", "{out}/c.png"], [], 0.01, 2, False, False),
    "plan --angle-deg": (["plan", "turn", "-o", "{out}/p.json"], [], 0, 80, True, False),
    "plan --dx": (["plan", "transfer", "-o", "{out}/p.json"], [], -2, 2, False, False),
    "plan --from-x": (["plan", "turn", "-o", "{out}/p.json"], [], -2, 2, False, False),
    "plan --fos": (["plan", "turn", "-o", "{out}/p.json"], [], 1, 10, False, False),
    "plan --knots": (["plan", "turn", "-o", "{out}/p.json"], [], 10, 1000, False, True),
    "show --fps": (["show", "{plan}", "-o", "{out}/s.png"], [], 1, 60, False, True),
    "schedule --time-scale": (["schedule", "{out}/none.toml"], [], 0, 1e6, True, False),
}


def _valid(text: str, lo, hi, lo_open, integer, is_list) -> bool:
    """Whether ``text`` is a value the option accepts (those are left out: they would start
    the command's real work)."""
    try:
        values = floats(text) if is_list else [int(text) if integer else float(text)]
    except Exception:
        return False
    return all(math.isfinite(v) and (lo < v if lo_open else lo <= v) and v <= hi for v in values)


def _malformed_values(lo, hi, integer, is_list):
    numbers = st.one_of(
        st.floats(allow_nan=True, allow_infinity=True).map(repr),
        st.floats(max_value=lo, allow_nan=False).map(repr),
        st.floats(min_value=hi, allow_nan=False, allow_infinity=True).map(repr),
        st.integers(max_value=int(lo)).map(str), st.integers(min_value=int(hi)).map(str),
        st.sampled_from(["nan", "inf", "-inf", "1e999", "-1e999", "NaN", "", " ", "1,2",
                         "0x10", "1/2", "true", "None", "1e-999", "--", "٣"]),
        st.text(max_size=12))
    if integer:
        numbers = st.one_of(numbers, st.floats(lo, hi).filter(lambda v: v != int(v)).map(repr))
    if is_list:
        numbers = st.one_of(numbers, st.lists(numbers, min_size=2, max_size=5).map(",".join),
                            st.sampled_from(["0.1,0.2,...,1e9", "0.1,0.2,...", "...", "0.1,...,1",
                                             ",".join(["0.5"] * 101), "0.2,0.1,...,0.05"]))
    return numbers


@pytest.mark.parametrize("option", list(OPTIONS))
def test_malformed_option_value_is_a_usage_error(option, small_plan, tmp_path, capsys):
    before, after, lo, hi, lo_open, integer = OPTIONS[option]
    is_list = option == "slip-curve --mu"
    flag = option.split()[1]
    fill = {"out": str(tmp_path), "plan": str(small_plan[1])}
    argv0 = [a.format(**fill) for a in before]

    @OPTION_EXAMPLES
    @given(_malformed_values(lo, hi, integer, is_list).filter(
        lambda s: not _valid(s, lo, hi, lo_open, integer, is_list)))
    def prop(value):
        code, out, err = cli([*argv0, f"{flag}={value}", *after], capsys)
        assert_clear_error(code, out, err, f"{option} {value!r}")

    prop()
    assert not list(tmp_path.iterdir())          # nothing was written


@pytest.mark.parametrize("kind", KIND_NAMES)
@pytest.mark.parametrize("what", ["directory", "device", "pipe", "binary"])
def test_a_path_that_is_no_file_of_its_kind_is_a_one_line_error(kinds, kind, what, tmp_path,
                                                                capsys):
    """A directory, a device, a pipe or a binary file given where a file goes: exit 2, one
    line naming the path and what it is, at once (``cradle check /dev/zero`` read the
    endless device until the kernel killed it; a pipe would have waited for a writer)."""
    import os

    if what == "directory":
        path, says = tmp_path, "is a directory"
    elif what == "device":
        path, says = "/dev/zero", "is a device"
        if not os.path.exists(path):
            pytest.skip("no /dev/zero here")
    elif what == "pipe":
        path, says = tmp_path / "fifo", "is a pipe"
        os.mkfifo(path)
    else:
        path, says = tmp_path / "binary", "not UTF-8 text"
        path.write_bytes(b"\xff\xfe\x00garbage")
    code, out, err = cli(kinds[kind].argv(str(path)), capsys)
    assert_clear_error(code, out, err, f"{kind} {what}")
    assert str(path) in err and says in err, err
