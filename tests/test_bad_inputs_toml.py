"""Enumerated bad TOML files (patient, scenario, reproduce configuration): malformed, wrongly encoded,
wrong types, unknown keys, out of range; each answered by a typed error naming field, value and allowed."""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from pathlib import Path

import pytest

from bad_inputs_util import Case, ids, outcome
from lvadcore import Patient, reproduce_config
from lvadcore import scenarios as sc
from lvadcore.errors import FormatError, InvalidValueError, LvadError, UnknownNameError

DIR = Path(tempfile.mkdtemp(prefix="lvad-toml-"))
_n = 0


def file(content: str | bytes) -> Path:
    """A new file holding `content` (text as UTF-8, bytes as they are)."""
    global _n
    _n += 1
    p = DIR / f"f{_n:03d}.toml"
    p.write_bytes(content.encode("utf-8") if isinstance(content, str) else content)
    return p


def patient(content: str | bytes) -> tuple[Callable[[], object], str]:
    p = file(content)
    return (lambda: Patient.from_toml(p)), str(p)


def scen(content: str | bytes) -> tuple[Callable[[], object], str]:
    p = file(content)
    return (lambda: sc.load_toml(p)), str(p)


def repro(content: str | bytes) -> tuple[Callable[[], object], str]:
    p = file(content)
    return (lambda: reproduce_config.load(p)), str(p)


Loader = Callable[[str | bytes], tuple[Callable[[], object], str]]

# Files no TOML reader accepts, or that are not UTF-8 text: (id, bytes or text, needle of the position).
MALFORMED: list[tuple[str, str | bytes, str]] = [
    ("unclosed string", 'preset = "default\n', "line 1"),
    ("unclosed table header", "[overrides\nr_sa = 1\n", "line 1"),
    ("missing equals", "preset default\n", "line 1"),
    ("missing value", "\n\nr_sa =\n", "line 3"),
    ("duplicate key", "r_sa = 1\nr_sa = 2\n", "line 2"),
    ("duplicate table", "[overrides]\nr_sa = 1\n[overrides]\nr_pa = 1\n", "line 3"),
    ("bad escape", 'preset = "de\\qfault"\n', "line 1"),
    ("unclosed array", "x = [1, 2\n", "Unclosed array"),
    ("unclosed inline table", "x = {a = 1\n", "line 1"),
    ("trailing comma inline table", "x = {a = 1,}\n", "line 1"),
    ("bare key with space", "r sa = 1\n", "line 1"),
    ("leading zero integer", "r_sa = 01\n", "line 1"),
    ("two values on a line", "r_sa = 1 r_pa = 2\n", "line 1"),
    ("control character", 'preset = "a\x07b"\n', "line 1"),
]
ENCODINGS: list[tuple[str, bytes]] = [
    ("latin-1 text", 'preset = "d\xe9fault"\n'.encode("latin-1")),
    ("utf-16 with BOM", 'preset = "default"\n'.encode("utf-16")),
    ("binary garbage", bytes(range(256))),
    ("truncated utf-8 sequence", b'preset = "\xe2\x82"\n'),
    ("gzip magic", b"\x1f\x8b\x08\x00\x00\x00\x00\x00"),
]


def malformed_cases(group: str, loader: Loader) -> list[Case]:
    out: list[Case] = []
    for name, text, where in MALFORMED:
        call, path = loader(text)
        out.append((f"{group}: malformed {name}", call, FormatError, [path, where, "TOML"]))
    for name, raw in ENCODINGS:
        call, path = loader(raw)
        out.append((f"{group}: encoding {name}", call, FormatError, [path]))
    missing = str(DIR / f"missing-{group}.toml")
    loaders = {"patient": Patient.from_toml, "scenario": sc.load_toml, "reproduce": reproduce_config.load}
    load = loaders[group]
    out.append((f"{group}: missing file", lambda: load(missing), FormatError, [missing]))
    out.append((f"{group}: a directory", lambda: load(DIR), FormatError, [str(DIR)]))
    return out


def typed(group: str, loader: Loader, rows: list[tuple[str, str, type[LvadError], list[str]]]) -> list[Case]:
    return [(f"{group}: {name}", loader(text)[0], error, needles) for name, text, error, needles in rows]


PATIENT_ROWS: list[tuple[str, str, type[LvadError], list[str]]] = [
    ("preset int", "preset = 3\n", InvalidValueError, ["preset", "3", "default"]),
    ("preset array", 'preset = ["default"]\n', InvalidValueError, ["preset", "['default']"]),
    ("preset unknown", 'preset = "defualt"\n', UnknownNameError, ["preset", "defualt", "default"]),
    ("preset table", "[preset]\nname = 1\n", InvalidValueError, ["preset", "{'name': 1}"]),
    ("overrides int", "overrides = 3\n", InvalidValueError, ["overrides", "3", "mapping"]),
    ("overrides string", 'overrides = "r_sa=1"\n', InvalidValueError, ["overrides", "'r_sa=1'", "mapping"]),
    ("overrides array of tables", "[[overrides]]\nr_sa = 1\n", InvalidValueError, ["overrides", "mapping"]),
    ("value string", '[overrides]\nr_sa = "1.1"\n', InvalidValueError, ["r_sa", "'1.1'", "real number"]),
    ("value bool", "[overrides]\nr_sa = true\n", InvalidValueError, ["r_sa", "True", "real number"]),
    ("value array", "[overrides]\nr_sa = [1.1]\n", InvalidValueError, ["r_sa", "[1.1]", "real number"]),
    ("value inline table", "[overrides]\nr_sa = {v = 1}\n", InvalidValueError, ["r_sa", "{'v': 1}"]),
    ("value datetime", "[overrides]\nr_sa = 1979-05-27T07:32:00Z\n", InvalidValueError, ["r_sa", "datetime"]),
    ("value date", "[overrides]\nt_c = 2024-01-01\n", InvalidValueError, ["t_c", "date"]),
    ("value nan", "[overrides]\nr_sa = nan\n", InvalidValueError, ["r_sa", "nan", "finite"]),
    ("value inf", "[overrides]\nr_sa = inf\n", InvalidValueError, ["r_sa", "inf", "finite"]),
    ("value -inf", "[overrides]\nv_total = -inf\n", InvalidValueError, ["v_total", "-inf"]),
    ("value above range", "[overrides]\ne_es_lvf = 100\n", InvalidValueError, ["e_es_lvf", "100", "20"]),
    ("value below range", "[overrides]\nv_total = 0\n", InvalidValueError, ["v_total", "0", "1000"]),
    (
        "value huge integer",
        "[overrides]\nv_total = 9223372036854775807\n",
        InvalidValueError,
        ["v_total", "9.22337e+18", "12000"],
    ),
    ("value negative zero below", "[overrides]\nt_c = -0.0\n", InvalidValueError, ["t_c", "-0", "0.25"]),
    ("flat value out of range", "t_c = 10.0\n", InvalidValueError, ["t_c", "10", "3"]),
    ("unknown nested name", "[overrides]\nr_sx = 1\n", UnknownNameError, ["r_sx", "r_sa"]),
    ("unknown flat name", "heart_rate = 60\n", UnknownNameError, ["heart_rate"]),
    ("unknown table", "[pump]\nspeed = 2800\n", UnknownNameError, ["pump"]),
    ("quoted key with dot", '[overrides]\n"r_sa.x" = 1\n', UnknownNameError, ["r_sa.x"]),
    ("name flat and nested", "r_sa = 1.0\n[overrides]\nr_sa = 1.1\n", InvalidValueError, ["r_sa", "once"]),
    ("dotted overrides key", "overrides.r_sa = 100.0\n", InvalidValueError, ["r_sa", "100", "20"]),
    (
        "cross check systole longer than cycle",
        "[overrides]\nt_c = 0.3\nt_sys0 = 1.0\n",
        InvalidValueError,
        ["t_sys0"],
    ),
]

_SC = '[[scenario]]\nname = "s1"\n'
SCENARIO_ROWS: list[tuple[str, str, type[LvadError], list[str]]] = [
    ("empty file", "", FormatError, ["scenario", "[[scenario]]"]),
    ("scenario a table", '[scenario]\nname = "x"\n', FormatError, ["scenario", "[[scenario]]"]),
    ("scenario an int", "scenario = 3\n", FormatError, ["scenario", "3"]),
    (
        "unknown top-level key",
        "version = 1\n" + _SC + '[[scenario.shift]]\nfrom = "sv"\nto = "ra"\nvolume_ml = 1\n',
        FormatError,
        ["version", "scenario"],
    ),
    ("unknown scenario key", _SC + "when = 3\n", FormatError, ["scenario[0]", "'when'", "name, description"]),
    (
        "missing name",
        "[[scenario]]\n[[scenario.shift]]\nfrom = 'sv'\nto = 'ra'\nvolume_ml = 1\n",
        InvalidValueError,
        ["scenario[0].name", "None", "letters"],
    ),
    ("name int", "[[scenario]]\nname = 3\n", InvalidValueError, ["scenario[0].name", "3"]),
    (
        "name with space",
        '[[scenario]]\nname = "my run"\n',
        InvalidValueError,
        ["scenario[0].name", "'my run'"],
    ),
    (
        "name too long",
        f'[[scenario]]\nname = "{"a" * 65}"\n',
        InvalidValueError,
        ["scenario[0].name", "1-64"],
    ),
    (
        "name of Table II",
        '[[scenario]]\nname = "exercise"\n[[scenario.change]]\nparam = "r_sa"\nfactor = 2\n',
        InvalidValueError,
        ["scenario[0].name", "exercise", "new name"],
    ),
    (
        "name twice",
        (_SC + '[[scenario.change]]\nparam = "r_sa"\nfactor = 2\n') * 2,
        InvalidValueError,
        ["scenario[1].name", "s1", "new name"],
    ),
    ("description int", _SC + "description = 5\n", FormatError, ["scenario[0].description", "5"]),
    ("changes nothing", _SC, FormatError, ["scenario[0]", "s1", "at least one"]),
    (
        "change a table not array",
        _SC + '[scenario.change]\nparam = "r_sa"\nfactor = 2\n',
        FormatError,
        ["scenario[0].change", "[[...]]"],
    ),
    (
        "change unknown key",
        _SC + '[[scenario.change]]\nparam = "r_sa"\nfactor = 2\nramp = 1\n',
        FormatError,
        ["scenario[0].change[0]", "'ramp'", "param"],
    ),
    (
        "change unknown param",
        _SC + '[[scenario.change]]\nparam = "r_sx"\nfactor = 2\n',
        UnknownNameError,
        ["r_sx", "r_sa"],
    ),
    (
        "change param missing",
        _SC + "[[scenario.change]]\nfactor = 2\n",
        UnknownNameError,
        ["parameter", "None"],
    ),
    (
        "change no target",
        _SC + '[[scenario.change]]\nparam = "r_sa"\n',
        FormatError,
        ["scenario[0].change[0]", "exactly one of value, factor, delta, value_dyn", "none"],
    ),
    (
        "change two targets",
        _SC + '[[scenario.change]]\nparam = "r_sa"\nfactor = 2\nvalue = 1\n',
        FormatError,
        ["scenario[0].change[0]", "exactly one", "value, factor"],
    ),
    (
        "change factor zero",
        _SC + '[[scenario.change]]\nparam = "r_sa"\nfactor = 0\n',
        InvalidValueError,
        ["scenario[0].change[0].factor", "0", "0 < factor <= 100"],
    ),
    (
        "change factor huge",
        _SC + '[[scenario.change]]\nparam = "r_sa"\nfactor = 1e6\n',
        InvalidValueError,
        ["scenario[0].change[0].factor", "1e+06", "100"],
    ),
    (
        "change factor string",
        _SC + '[[scenario.change]]\nparam = "r_sa"\nfactor = "2"\n',
        InvalidValueError,
        ["scenario[0].change[0].factor", "'2'"],
    ),
    (
        "change value above range",
        _SC + '[[scenario.change]]\nparam = "r_sa"\nvalue = 50\n',
        InvalidValueError,
        ["scenario[0].change[0].value", "50", "20"],
    ),
    (
        "change value nan",
        _SC + '[[scenario.change]]\nparam = "r_sa"\nvalue = nan\n',
        InvalidValueError,
        ["scenario[0].change[0].value", "nan"],
    ),
    (
        "change delta too big",
        _SC + '[[scenario.change]]\nparam = "r_sa"\ndelta = 100\n',
        InvalidValueError,
        ["scenario[0].change[0].delta", "100", "|delta|"],
    ),
    (
        "change value_dyn not a resistance",
        _SC + '[[scenario.change]]\nparam = "t_c"\nvalue_dyn = 800\n',
        InvalidValueError,
        ["scenario[0].change[0].value_dyn", "t_c", "resistance"],
    ),
    (
        "change value_dyn out of range",
        _SC + '[[scenario.change]]\nparam = "r_sa"\nvalue_dyn = 1e9\n',
        InvalidValueError,
        ["scenario[0].change[0].value_dyn", "1e+09", "dyn*s/cm^5"],
    ),
    (
        "change tau negative",
        _SC + '[[scenario.change]]\nparam = "r_sa"\nfactor = 2\ntau = -1\n',
        InvalidValueError,
        ["scenario[0].change[0].tau", "-1", "0 <= tau <= 1000"],
    ),
    (
        "change tau huge",
        _SC + '[[scenario.change]]\nparam = "r_sa"\nfactor = 2\ntau = 5000\n',
        InvalidValueError,
        ["scenario[0].change[0].tau", "5000", "1000"],
    ),
    (
        "change delay negative",
        _SC + '[[scenario.change]]\nparam = "r_sa"\nfactor = 2\ndelay = -5\n',
        InvalidValueError,
        ["scenario[0].change[0].delay", "-5", "0 <= delay"],
    ),
    (
        "change delay bool",
        _SC + '[[scenario.change]]\nparam = "r_sa"\nfactor = 2\ndelay = true\n',
        InvalidValueError,
        ["scenario[0].change[0].delay", "True"],
    ),
    (
        "heart_rate both",
        _SC + "[[scenario.heart_rate]]\nfactor = 1.2\nbpm = 80\n",
        FormatError,
        ["scenario[0].heart_rate[0]", "exactly one of factor, bpm"],
    ),
    (
        "heart_rate factor low",
        _SC + "[[scenario.heart_rate]]\nfactor = 0.1\n",
        InvalidValueError,
        ["scenario[0].heart_rate[0].factor", "0.1", "0.2 <= factor <= 5"],
    ),
    (
        "heart_rate bpm high",
        _SC + "[[scenario.heart_rate]]\nbpm = 400\n",
        InvalidValueError,
        ["scenario[0].heart_rate[0].bpm", "400", "240"],
    ),
    (
        "heart_rate unknown key",
        _SC + "[[scenario.heart_rate]]\nhr = 80\n",
        FormatError,
        ["scenario[0].heart_rate[0]", "'hr'", "factor, bpm"],
    ),
    (
        "shift unknown compartment",
        _SC + '[[scenario.shift]]\nfrom = "brain"\nto = "ra"\nvolume_ml = 100\n',
        UnknownNameError,
        ["scenario[0].shift[0].from", "'brain'", "outside"],
    ),
    (
        "shift to missing",
        _SC + '[[scenario.shift]]\nfrom = "sv"\nvolume_ml = 100\n',
        UnknownNameError,
        ["scenario[0].shift[0].to", "None", "outside"],
    ),
    (
        "shift same ends",
        _SC + '[[scenario.shift]]\nfrom = "sv"\nto = "sv"\nvolume_ml = 100\n',
        InvalidValueError,
        ["scenario[0].shift[0].to", "sv", "a different compartment"],
    ),
    (
        "shift no volume",
        _SC + '[[scenario.shift]]\nfrom = "sv"\nto = "ra"\n',
        FormatError,
        ["scenario[0].shift[0]", "volume_ml", "0 < volume_ml <= 5000"],
    ),
    (
        "shift volume zero",
        _SC + '[[scenario.shift]]\nfrom = "sv"\nto = "ra"\nvolume_ml = 0\n',
        InvalidValueError,
        ["scenario[0].shift[0].volume_ml", "0", "0 < volume_ml"],
    ),
    (
        "shift volume huge",
        _SC + '[[scenario.shift]]\nfrom = "sv"\nto = "ra"\nvolume_ml = 6000\n',
        InvalidValueError,
        ["scenario[0].shift[0].volume_ml", "6000", "5000"],
    ),
    (
        "shift tau zero",
        _SC + '[[scenario.shift]]\nfrom = "sv"\nto = "ra"\nvolume_ml = 1\ntau = 0\n',
        InvalidValueError,
        ["scenario[0].shift[0].tau", "0", "0 < tau"],
    ),
    (
        "shift compartment int",
        _SC + '[[scenario.shift]]\nfrom = 3\nto = "ra"\nvolume_ml = 1\n',
        UnknownNameError,
        ["scenario[0].shift[0].from", "3"],
    ),
    (
        "second scenario bad",
        _SC + '[[scenario.change]]\nparam = "r_sa"\nfactor = 2\n[[scenario]]\nname = "s2"\n'
        '[[scenario.change]]\nparam = "r_sa"\nfactor = -2\n',
        InvalidValueError,
        ["scenario[1].change[0].factor", "-2"],
    ),
]

REPRO_ROWS: list[tuple[str, str, type[LvadError], list[str]]] = [
    ("unknown section", "[studdy]\npreset = 'default'\n", UnknownNameError, ["studdy", "study"]),
    ("unknown key", "[study]\npresett = 'default'\n", UnknownNameError, ["'presett'", "study", "preset"]),
    ("section a value", "study = 3\n", InvalidValueError, ["study", "3", "table"]),
    ("preset unknown", "[study]\npreset = 'x'\n", UnknownNameError, ["study.preset", "x", "default"]),
    ("spread one", "[study]\nspread = 1.0\n", InvalidValueError, ["study.spread", "1.0", "< 1"]),
    ("spread string", "[study]\nspread = '0.2'\n", InvalidValueError, ["study.spread", "'0.2'"]),
    ("threads negative", "[study]\nthreads = -1\n", InvalidValueError, ["study.threads", "-1", ">= 0"]),
    ("threads float", "[study]\nthreads = 2.0\n", InvalidValueError, ["study.threads", "2.0", "integer"]),
    (
        "patients zero",
        "[train_cohort]\npatients = 0\n",
        InvalidValueError,
        ["train_cohort.patients", "0", ">= 1"],
    ),
    (
        "patients bool",
        "[test_cohort]\npatients = true\n",
        InvalidValueError,
        ["test_cohort.patients", "True"],
    ),
    ("seed negative", "[train_cohort]\nseed = -1\n", InvalidValueError, ["train_cohort.seed", "-1", ">= 0"]),
    (
        "same seeds",
        "[train_cohort]\nseed = 7\n[test_cohort]\nseed = 7\n",
        InvalidValueError,
        ["test_cohort.seed", "7", "a different seed"],
    ),
    ("speeds empty", "[train_cohort]\nspeeds = []\n", InvalidValueError, ["train_cohort.speeds", "[]"]),
    (
        "speeds out of range",
        "[train_cohort]\nspeeds = [2000, 5000]\n",
        InvalidValueError,
        ["train_cohort.speeds", "5000", "1800"],
    ),
    (
        "speeds a number",
        "[train_cohort]\nspeeds = 2800\n",
        InvalidValueError,
        ["train_cohort.speeds", "2800"],
    ),
    (
        "scenarios unknown",
        "[train_cohort]\nscenarios = ['sleep']\n",
        UnknownNameError,
        ["train_cohort.scenarios", "sleep"],
    ),
    (
        "scenarios twice",
        "[test_cohort]\nscenarios = ['exercise', 'exercise']\n",
        InvalidValueError,
        ["test_cohort.scenarios", "once"],
    ),
    (
        "exercise_hr unknown",
        "[scenarios]\nexercise_hr = 'fast'\n",
        InvalidValueError,
        ["scenarios.exercise_hr", "'fast'", "relative, absolute"],
    ),
    ("tau zero", "[scenarios]\ntau = 0\n", InvalidValueError, ["scenarios.tau", "0", "< value"]),
    ("t_end before scenario", "[protocol]\nt_end = 60.0\n", InvalidValueError, ["protocol.t_end", "60"]),
    (
        "t_control too early",
        "[protocol]\nt_control = 26.0\n",
        InvalidValueError,
        ["protocol.t_control", "26"],
    ),
    ("co_range triple", "[protocol]\nco_range = [1.0, 2.0, 3.0]\n", InvalidValueError, ["protocol.co_range"]),
    (
        "co_range reversed",
        "[protocol]\nco_range = [6.0, 4.0]\n",
        InvalidValueError,
        ["protocol.co_range", "low < high"],
    ),
    (
        "grid_step zero",
        "[protocol]\ngrid_step = 0\n",
        InvalidValueError,
        ["protocol.grid_step", "0", "1 <= value"],
    ),
    (
        "length too short",
        "[windows]\nlength = 8\n",
        InvalidValueError,
        ["windows.length", "8", "16 <= value"],
    ),
    ("fc empty", "[network]\nfc = []\n", InvalidValueError, ["network.fc", "[]"]),
    ("fc negative", "[network]\nfc = [100, -20]\n", InvalidValueError, ["network.fc", "-20"]),
    ("dropout one", "[network]\ndropout = 1.0\n", InvalidValueError, ["network.dropout", "1.0"]),
    (
        "batch_norm string",
        "[network]\nbatch_norm = 'yes'\n",
        InvalidValueError,
        ["network.batch_norm", "'yes'", "true or false"],
    ),
    ("lr zero", "[training]\nlr = 0.0\n", InvalidValueError, ["training.lr", "0.0", "0 < value"]),
    (
        "lr_schedule unknown",
        "[training]\nlr_schedule = 'step'\n",
        InvalidValueError,
        ["training.lr_schedule", "'step'", "constant, cosine"],
    ),
    ("iterations zero", "[training]\niterations = 0\n", InvalidValueError, ["training.iterations", "0"]),
    (
        "estimator unknown",
        "[model]\nestimator = 'mean'\n",
        InvalidValueError,
        ["model.estimator", "'mean'", "folds, final"],
    ),
    (
        "bn_recalibrate negative",
        "[training]\nbn_recalibrate = -1\n",
        InvalidValueError,
        ["training.bn_recalibrate", "-1", ">= 0"],
    ),
    (
        "ema at 1",
        "[training]\nema = 1.0\n",
        InvalidValueError,
        ["training.ema", "1.0", "value < 1"],
    ),
    (
        "ema without recalibration",
        "[training]\nema = 0.99\n",
        InvalidValueError,
        ["training.bn_recalibrate", ">= 1 when ema > 0"],
    ),
    (
        "dedupe word",
        "[training]\ndedupe = 'yes'\n",
        InvalidValueError,
        ["training.dedupe", "'yes'"],
    ),
    (
        "preload_band reversed",
        "[protocol]\npreload_band = [14.0, 4.0]\n",
        InvalidValueError,
        ["protocol.preload_band", "[14.0, 4.0]", "low < high"],
    ),
    (
        "preload_band word",
        "[protocol]\npreload_band = 'off'\n",
        InvalidValueError,
        ["protocol.preload_band", "'off'", "[low, high]"],
    ),
    (
        "preload_band above range",
        "[protocol]\npreload_band = [4.0, 99.0]\n",
        InvalidValueError,
        ["preload_band[1]", "99.0"],
    ),
    (
        "tuning unknown",
        "[protocol]\ntuning = 'clinic'\n",
        InvalidValueError,
        ["protocol.tuning", "'clinic'", "clinical, paper"],
    ),
    (
        "old band key",
        "[protocol]\ntarget_band = [4.0, 16.0]\n",
        UnknownNameError,
        ["target_band"],
    ),
    ("cv mode unknown", "[cv]\nmode = 'loo'\n", InvalidValueError, ["cv.mode", "'loo'", "random, patient"]),
    ("folds one", "[cv]\nfolds = 1\n", InvalidValueError, ["cv.folds", "1", ">= 2"]),
    (
        "folds above groups",
        "[cv]\nmode = 'patient'\nfolds = 17\n",
        InvalidValueError,
        ["cv.folds", "17", "2 <= folds <= 16"],
    ),
    ("law unknown", "[controller]\nlaw = 'pid'\n", InvalidValueError, ["controller.law", "'pid'", "ffdl"]),
    ("u_scale zero", "[controller]\nu_scale = 0\n", InvalidValueError, ["controller.u_scale", "0"]),
    ("settings a number", "[controller]\nsettings = 3\n", InvalidValueError, ["controller.settings", "3"]),
    (
        "settings unknown key",
        "[controller.settings]\ngain = 1\n",
        UnknownNameError,
        ["controller.settings", "'gain'"],
    ),
    (
        "settings eta negative",
        "[controller.settings]\neta = -1.0\n",
        InvalidValueError,
        ["controller.settings.eta", "-1"],
    ),
    (
        "settings ly zero",
        "[controller.settings]\nly = 0\n",
        InvalidValueError,
        ["controller.settings.ly", "0"],
    ),
]

CASES: list[Case] = [
    *malformed_cases("patient", patient),
    *malformed_cases("scenario", scen),
    *malformed_cases("reproduce", repro),
    *typed("patient", patient, PATIENT_ROWS),
    *typed("scenario", scen, SCENARIO_ROWS),
    *typed("reproduce", repro, REPRO_ROWS),
]


@pytest.mark.parametrize(("call", "error", "needles"), [c[1:] for c in CASES], ids=ids(CASES))
def test_bad_toml(call: Callable[[], object], error: type[LvadError], needles: list[str]) -> None:
    problem = outcome(call, error, needles)
    assert not problem, problem
