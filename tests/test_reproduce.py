"""`lvadcore reproduce`: the whole pipeline at a tiny size, its report, resuming, and config errors."""

from __future__ import annotations

import json
import math
import re
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("matplotlib")

from lvadcore import reproduce
from lvadcore.cli import main
from lvadcore.errors import FormatError, InvalidValueError, UnknownNameError
from lvadcore.reproduce_config import defaults, load, merge, to_toml

# 3 patients x 2 scenarios x 2 speeds of 22 s, 2 folds of 8 iterations, 2 test patients x 2 scenarios.
TINY: dict[str, dict[str, Any]] = {
    "study": {"threads": 2},
    "train_cohort": {"patients": 3, "speeds": [2600.0, 3000.0], "scenarios": ["falling_svr", "postural"]},
    "test_cohort": {"patients": 2, "scenarios": ["falling_svr", "rising_pvr"]},
    "protocol": {"t_pump_on": 5.0, "t_control": 11.0, "t_scenario": 14.0, "t_end": 22.0},
    "training": {"iterations": 8, "batch_size": 64},
    "cv": {"folds": 2},
}


def tiny(**changes: dict[str, Any]) -> dict[str, dict[str, Any]]:
    user = {k: dict(v) for k, v in TINY.items()}
    for section, keys in changes.items():
        user.setdefault(section, {}).update(keys)
    return merge(defaults(), user)


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, dict[str, Any]]]:
    out = tmp_path_factory.mktemp("reproduce") / "out"
    records = reproduce.run(tiny(), out, progress=False, echo=False)
    assert [r["skipped"] for r in records.values()] == [False] * len(reproduce.STAGES)
    return out, records


def _finite(x: Any) -> bool:
    return isinstance(x, int | float) and math.isfinite(x)


def test_report_and_results(study: tuple[Path, dict[str, dict[str, Any]]]) -> None:
    out, _ = study
    md = (out / "report.md").read_text(encoding="utf-8")
    page = (out / "report.html").read_text(encoding="utf-8")
    for title in ("Table III", "Table IV", "Table V", "Model assumptions", "Configuration"):
        assert title in md and title in page
    assert "| Average |" in md and "All scenarios" in md
    # The pooled line sets the run's preload level beside the one the paper's RPC and CV imply.
    assert "the paper's RPC and CV put its own at 5.77 mmHg (mean = RPC / 1.96 / CV)" in md
    assert re.search(r"Mean preload of the pairs -?\d+\.\d\d mmHg", md)
    # The introduction names the optimiser the run used (the default decays the weights).
    assert (
        "8 AdamW (decoupled weight decay 3) iterations at batch 64, each network's output recalibrated on "
        "its training windows (kept as trained where the fitted slope is outside 0.5-2). Unseen" in md
    )
    # Self-contained: every image is a data URI, and there are the expected figures.
    srcs = re.findall(r'src="([^"]*)"', page)
    assert len(srcs) >= 7 and all(s.startswith("data:image/png;base64,") for s in srcs)
    assert "<link" not in page and "<script" not in page
    doc = json.loads((out / "results.json").read_text(encoding="utf-8"))
    assert {"table3", "table4", "table5", "config"} <= set(doc)
    t3 = doc["table3"]
    assert len(t3["folds"]) == 2
    for part in (*t3["folds"], t3["average"]):
        assert all(_finite(v) for v in part["ours"].values())
        assert all(_finite(v) for v in part["paper"].values())
    assert set(doc["table4"]) == {"falling_svr", "rising_pvr", "all"}
    assert all(_finite(v) for v in doc["table4"]["all"]["ours"].values())
    assert doc["table4"]["all"]["paper"]["rmse"] == 0.84
    for variant in ("measured", "estimated"):
        t5 = doc["table5"][variant]
        assert t5["ours"]["runs_ok"] == 4 and t5["paper"]["suction_runs"] == 0
        assert isinstance(t5["ours"]["suction_runs"], int)
    assert doc["config"]["train_cohort"]["patients"] == 3
    assert (out / "model.safetensors").is_file()
    log = (out / "reproduce.log").read_text(encoding="utf-8")
    assert all(f"stage {s:<10} done in" in log for s in reproduce.STAGES)
    # The host probe is timed before every stage and at the end, and kept with the stage times.
    probes = [float(v) for v in re.findall(r"host probe (?:now )?([0-9.]+) ms", log)]
    assert len(probes) == len(reproduce.STAGES) + 1 and all(0.0 < v < 10_000.0 for v in probes)
    # results.json is written by the report stage, so it holds every stage before it.
    before_report = reproduce.STAGES[:-1]
    assert [doc["stages"][s]["host_probe_ms"] for s in before_report] == pytest.approx(
        probes[: len(before_report)], abs=0.051
    )
    assert "| host probe (ms) |" in md and "Host probe: the median time" in page


def test_the_report_in_a_browser(study: tuple[Path, dict[str, dict[str, Any]]]) -> None:
    """report.html as a reader sees it, in headless Chromium: every figure decodes (natural width
    > 0; a broken control image is seen as broken) and the tables and their headings are there."""
    from browser_util import chromium, render

    binary = chromium()
    if binary is None:
        pytest.skip("no Chromium binary found (optional: apt-get install chromium; docs/development.md)")
    out, _ = study
    page = out / "report.html"
    facts = render(page, binary)
    assert facts["control_loaded"] is False  # the check sees a broken image
    srcs = re.findall(r"<img [^>]*src=", page.read_text(encoding="utf-8"))
    assert facts["images"] == len(srcs) >= 7
    assert facts["loaded"] == facts["images"] and min(facts["widths"]) > 0, facts["widths"]
    assert len(facts["tables"]) >= 5 and min(facts["tables"]) >= 2  # a header and a row at least
    headings = " | ".join(facts["headings"])
    for title in ("Table III", "Table IV", "Table V", "Model assumptions", "Configuration"):
        assert title in headings, headings


def test_the_reference_cnn_runs_the_same_evaluation(study: tuple[Path, dict[str, dict[str, Any]]]) -> None:
    """By default the shipped CNN goes through the evaluate stage's closed loop on the same test
    patients: the same measured-preload and constant-speed runs, its own estimated-preload ones."""
    from lvadcore.export import DEFAULT_MODEL, model_identity, read_safetensors, short_identity

    out, records = study
    ref = records["reference"]["info"]
    assert ref["model"] == str(DEFAULT_MODEL) and "refused" not in ref
    assert ref["identity"] == model_identity(read_safetensors(DEFAULT_MODEL)[1])
    assert ref["train_patients"] == 600 and ref["runs"] == 12 and ref["failures"] == 0
    ev = json.loads((out / "evaluate" / "results.json").read_text(encoding="utf-8"))
    for variant in ("measured", "constant"):  # the same runs, so the same counts
        for k in ("runs_ok", "suction_runs", "congestion_runs"):
            assert ref["table5"][variant][k] == ev["table5"][variant][k]
    assert all(_finite(ref["all"][k]) for k in ("r", "rmse", "rpc", "cv_pct", "bias"))
    # An 8-iteration CNN and the shipped one estimate differently.
    assert ref["all"]["rmse"] != pytest.approx(ev["table4"]["all"]["rmse"])
    md = (out / "report.md").read_text(encoding="utf-8")
    assert "## Reference CNN on the same test cohort" in md
    row = next(line for line in md.splitlines() if line.startswith("| default_cnn.safetensors ("))
    assert short_identity(ref["identity"]) in row and "trained on 600 patients" in row
    assert f"| {ref['all']['rmse']:.2f} |" in row
    assert "| this reproduction (3 training patients) |" in md
    doc = json.loads((out / "results.json").read_text(encoding="utf-8"))
    assert doc["reference"]["identity"] == ref["identity"]


def test_the_reference_stage_is_off_or_refused_without_failing(tmp_path: Path) -> None:
    from lvadcore.reproduce_report import reference_info

    off = tiny(reference={"model": "off"})
    assert reproduce.reference_path(off) is None
    assert reproduce._reference(off, tmp_path, tmp_path / "r", False) == {"model": "off"}
    assert reference_info({"reference": {"info": {"model": "off"}}}) is None
    assert reference_info({}) is None  # a run from before the stage existed
    # The shipped CNN was trained on cohort seed 2: a test cohort of that seed is refused, and the
    # reproduction records why instead of failing.
    seed2 = tiny(test_cohort={"seed": 2})
    info = reproduce._reference(seed2, tmp_path, tmp_path / "r2", False)
    assert info["model"].endswith("default_cnn.safetensors") and "'seed': 2 is the seed" in info["refused"]


def test_rerun_skips_and_a_controller_change_reruns_only_what_depends_on_it(
    study: tuple[Path, dict[str, dict[str, Any]]], tmp_path: Path
) -> None:
    src, first = study
    out = tmp_path / "out"
    shutil.copytree(src, out)
    again = reproduce.run(tiny(), out, progress=False, echo=False)
    assert all(r["skipped"] for r in again.values())
    assert [again[s]["finished"] for s in reproduce.STAGES] == [
        first[s]["finished"] for s in reproduce.STAGES
    ]

    changed = reproduce.run(tiny(controller={"u_scale": 12.0}), out, progress=False, echo=False)
    ran = [s for s, r in changed.items() if not r["skipped"]]
    assert ran == ["evaluate", "reference", "report"]
    doc = json.loads((out / "results.json").read_text(encoding="utf-8"))
    assert doc["config"]["controller"]["u_scale"] == 12.0
    ev = json.loads((out / "evaluate" / "results.json").read_text(encoding="utf-8"))
    assert ev["config"]["controllers"]["measured"]["u_scale"] == pytest.approx(12.0)


def test_the_closed_loop_cnn_is_the_fold_ensemble_or_a_final_fit(
    study: tuple[Path, dict[str, dict[str, Any]]], tmp_path: Path
) -> None:
    """By default the model stage averages the CV fold models (no training); `[model] estimator =
    "final"` trains one CNN on every window instead (the paper's), and reruns only the model and
    what follows."""
    from lvadcore import _core
    from lvadcore.export import ENSEMBLE_FORMAT, read_safetensors

    src, first = study
    _, meta = read_safetensors(src / "model" / "model.safetensors")
    assert meta["format"] == ENSEMBLE_FORMAT and meta["members"] == "2"
    for m in range(2):
        _, fold = read_safetensors(src / "cv" / "folds" / f"fold_{m + 1}.safetensors")
        assert meta[f"members.{m}.checksum"] == fold["checksum"]
        # Recalibrated by default; 8 iterations on 3 patients may not learn enough for the map.
        fold_info = json.loads(fold["train_info"])
        assert "recalibration" in fold_info or "slope" in fold_info["recalibration_skipped"]
    assert _core.CnnModel(str(src / "model.safetensors")).members == 2
    cv_doc = json.loads((src / "cv" / "cv.json").read_text())
    assert json.loads(meta["train_info"])["windows"] == cv_doc["windows"]
    info = first["model"]["info"]
    assert info["estimator"] == "folds" and info["fit_seconds"] == 0.0
    out = tmp_path / "out"
    shutil.copytree(src, out)
    final = reproduce.run(tiny(model={"estimator": "final"}), out, progress=False, echo=False)
    assert [s for s, r in final.items() if not r["skipped"]] == ["model", "evaluate", "report"]
    assert _core.CnnModel(str(out / "model.safetensors")).members == 1
    info = final["model"]["info"]
    assert info["estimator"] == "final" and info["fit_seconds"] > 0 and _finite(info["training_rmse"])


def test_fingerprints_follow_the_dependencies() -> None:
    fps, fps2, fps3 = _stage_prints(tiny(), tiny(training={"iterations": 9}), tiny(study={"threads": 1}))
    # The reference CNN's evaluation does not read the training: it keeps its fingerprint.
    assert [fps[s] == fps2[s] for s in reproduce.STAGES] == [True, False, False, False, True, False]
    assert fps3 == fps
    # The fold ensemble is built from the CV's models: a CV change reaches it, not a final fit.
    for estimator, model_changes in (("folds", True), ("final", False)):
        fa, fb = _stage_prints(
            tiny(model={"estimator": estimator}), tiny(model={"estimator": estimator}, cv={"folds": 3})
        )
        assert fa["cv"] != fb["cv"] and (fa["model"] != fb["model"]) == model_changes


def _stage_prints(*cfgs: Any) -> list[dict[str, str]]:
    """Every stage's fingerprint, upstream first, for each configuration."""
    out: list[dict[str, str]] = []
    for cfg in cfgs:
        fps: dict[str, str] = {}
        for s in reproduce.STAGES:
            fps[s] = reproduce.fingerprint(cfg, s, fps)
        out.append(fps)
    return out


def test_the_factor_shape_reaches_both_cohorts_and_every_stage(tmp_path: Path) -> None:
    """`[study] factor_shape` at its uniform default fingerprints as a config written before the key
    existed; another shape changes every stage (both cohorts are drawn with it)."""
    from lvadcore.cohort import make_cohort
    from lvadcore.dataset import open_dataset

    uniform, beta = tiny(), tiny(study={"factor_shape": 3.0})
    assert uniform["study"]["factor_shape"] == 1.0
    before = {k: dict(v) for k, v in uniform.items()}
    del before["study"]["factor_shape"]
    fa, fb, fc = _stage_prints(uniform, before, beta)
    assert fa == fb
    assert not any(fa[s] == fc[s] for s in reproduce.STAGES)
    reproduce._train_data(beta, tmp_path, tmp_path / "train_data", False)
    got = open_dataset(tmp_path / "train_data" / "data").cohort()
    tc = beta["train_cohort"]
    assert got.factor_shape == 3.0
    np.testing.assert_array_equal(
        got.values, make_cohort(tc["patients"], tc["seed"], factor_shape=3.0).values
    )


def test_tuning_reaches_the_test_protocol_and_only_the_evaluation() -> None:
    base = tiny()
    proto = reproduce.test_protocol(base)
    assert proto.tuning == "clinical" and proto.preload_band == (3.0, 15.0)  # the default
    assert reproduce.other_tuning(base) == "paper"
    paper = tiny(protocol={"tuning": "paper"})
    assert reproduce.test_protocol(paper).tuning == "paper" and reproduce.other_tuning(paper) == "clinical"
    banded = tiny(protocol={"preload_band": [4.0, 14.0]})
    assert reproduce.test_protocol(banded).preload_band == (4.0, 14.0)
    for other in (paper, banded):
        fps, fps2 = _stage_prints(base, other)
        # The tuning changes the evaluation and the report, not the training data, the CV or the model.
        assert [fps[s] == fps2[s] for s in reproduce.STAGES] == [True, True, True, False, False, False]


def test_print_config_round_trips(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for full in (False, True):
        path = tmp_path / f"c{full}.toml"
        path.write_text(to_toml(defaults(full)))
        assert load(path, full=False if not full else True) == load(None, full=full)
    assert main(["reproduce", "--print-config", "--full"]) == 0
    text = capsys.readouterr().out
    assert "patients = 100" in text and "iterations = 1000" in text and "batch_size = 1102" in text
    path = tmp_path / "full.toml"
    path.write_text(text)
    assert load(path)["train_cohort"]["patients"] == 100


@pytest.mark.parametrize(
    ("toml", "error", "field"),
    [
        ("[stduy]\npreset = 'default'\n", UnknownNameError, "stduy"),
        ("[study]\nthreds = 2\n", UnknownNameError, "study.threds"),
        ("[study]\nthreads = -1\n", InvalidValueError, "study.threads"),
        ("[study]\nspread = 1.5\n", InvalidValueError, "study.spread"),
        ("[study]\npreset = 'nope'\n", UnknownNameError, "study.preset"),
        ("[study]\nfactor_shape = 0\n", InvalidValueError, "study.factor_shape"),
        ("[train_cohort]\nspeeds = [1000.0]\n", InvalidValueError, "train_cohort.speeds[0]"),
        ("[train_cohort]\nscenarios = ['jogging']\n", UnknownNameError, "train_cohort.scenarios"),
        ("[test_cohort]\nseed = 1\n", InvalidValueError, "test_cohort.seed"),
        ("[cv]\nfolds = 17\nmode = 'patient'\n", InvalidValueError, "cv.folds"),
        ("[cv]\nmode = 'loo'\n", InvalidValueError, "cv.mode"),
        ("[train_cohort]\ndesign = 'latin'\n", InvalidValueError, "train_cohort.design"),
        # 3 patients of one run each are 3 runs: 4 random folds are too many.
        (
            "[train_cohort]\npatients = 3\ndesign = 'single'\n[cv]\nfolds = 4\nmode = 'random'\n",
            InvalidValueError,
            "cv.folds",
        ),
        ("[training]\nlr = 0.0\n", InvalidValueError, "training.lr"),
        ("[training]\nweight_decay = 15\n", InvalidValueError, "training.weight_decay"),
        ("[network]\nbatch_norm = 1\n", InvalidValueError, "network.batch_norm"),
        ("[network]\nwidth = 0\n", InvalidValueError, "network.width"),
        ("[protocol]\nt_end = 60.0\n", InvalidValueError, "protocol.t_end"),
        ("[controller.settings]\neta = 5.0\n", InvalidValueError, "controller.settings.eta"),
        ("[controller.settings]\ngain = 5.0\n", UnknownNameError, "controller.settings"),
        ("[reference]\nmodel = 'no/such/file.safetensors'\n", InvalidValueError, "reference.model"),
        ("[reference]\nmodel = 3\n", InvalidValueError, "reference.model"),
        ("[study\n", FormatError, "config"),
    ],
)
def test_bad_config_is_a_typed_error(tmp_path: Path, toml: str, error: type[Exception], field: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(toml)
    with pytest.raises(error) as info:
        load(path)
    assert getattr(info.value, "field", None) == field
    assert field.split(".")[-1].split("[")[0] in str(info.value)


def test_another_law_gets_its_own_default_settings(tmp_path: Path) -> None:
    path = tmp_path / "pi.toml"
    path.write_text("[controller]\nlaw = 'pi'\n")
    assert load(path)["controller"]["settings"] == {}
    assert reproduce.controller(load(path)).law == "pi"


def test_cli_errors(tmp_path: Path) -> None:
    assert main(["reproduce"]) == 2  # --out missing
    bad = tmp_path / "bad.toml"
    bad.write_text("[cv]\nfolds = 1\n")
    assert main(["reproduce", "--config", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert not (tmp_path / "o").exists()


def test_packaged_model_tables_are_current() -> None:
    """The report's assumptions for installations without the source tree come from a packaged copy
    of docs/model.md's tables; it must match the document (scripts/sync_model_tables.py)."""
    from lvadcore.reproduce_report import PACKAGED_TABLES, model_tables, packaged_tables_text

    doc = model_tables(
        (Path(__file__).resolve().parents[1] / "docs" / "model.md").read_text(encoding="utf-8")
    )
    assert set(doc) == {"assumptions", "calibration"}
    assert PACKAGED_TABLES.read_text(encoding="utf-8") == packaged_tables_text(doc), (
        "run python scripts/sync_model_tables.py"
    )
    assert model_tables(PACKAGED_TABLES.read_text(encoding="utf-8")) == doc


def test_host_probe_times_the_fixed_simulation(monkeypatch: pytest.MonkeyPatch) -> None:
    """The probe is the median of its repeats (robust to one slow repeat) of exactly the documented
    workload: the default patient, 2600 rpm, 120 s."""
    import importlib

    sim_module = importlib.import_module("lvadcore.simulate")  # the attribute is the function

    calls: list[tuple[str, float, float]] = []
    delays = iter([0.004, 0.050, 0.002])
    clock = [100.0]  # a fake clock that only the fake simulation advances: no wall time is measured

    def fake(patient: Any, speed: float, duration: float) -> None:
        calls.append((patient.preset, speed, duration))
        clock[0] += next(delays)

    monkeypatch.setattr(sim_module, "simulate", fake)
    monkeypatch.setattr(reproduce.time, "perf_counter", lambda: clock[0])
    ms = reproduce.host_probe(3)
    assert calls == [("default", 2600.0, 120.0)] * 3
    assert ms == pytest.approx(4.0)  # the median repeat, not the slow one (50 ms)


def test_cpu_accounting_reads_proc_stat(tmp_path: Path) -> None:
    """Busy and stolen shares from two /proc/stat readings (user nice system idle iowait irq softirq
    steal ...); unreadable or foreign files give None, and the stage log then says nothing of them."""
    from lvadcore.reproduce import _cpu_note, cpu_share, cpu_times

    a, b = tmp_path / "a", tmp_path / "b"
    a.write_text("cpu  100 0 20 800 10 0 5 65 0 0\ncpu0 1 2 3 4 5 6 7 8 0 0\n")
    b.write_text("cpu  400 0 40 1000 10 0 5 145 0 0\n")
    ta, tb = cpu_times(a), cpu_times(b)
    assert ta == (125, 65, 1000) and tb == (445, 145, 1600)
    share = cpu_share(ta, tb)
    assert share is not None
    assert share["busy_pct"] == pytest.approx(100 * 320 / 600)
    assert share["steal_pct"] == pytest.approx(100 * 80 / 600)
    assert _cpu_note(share) == " (CPU busy 53 %, stolen by the host 13 %)"
    assert cpu_times(tmp_path / "missing") is None
    (tmp_path / "bad").write_text("intr 1 2 3\n")
    assert cpu_times(tmp_path / "bad") is None
    (tmp_path / "nan").write_text("cpu  a b c d e f g h\n")
    assert cpu_times(tmp_path / "nan") is None
    assert cpu_share(None, tb) is None and cpu_share(tb, ta) is None and _cpu_note(None) == ""


def _script(name: str) -> Any:
    """scripts/NAME.py as a module."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "scripts" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _error_breakdown_script() -> Any:
    return _script("cv_error_breakdown")


def test_group_mean_share_by_hand() -> None:
    """A constant error per group is removed entirely; otherwise the share is 1 - MSE left / MSE."""
    import numpy as np

    share = _error_breakdown_script().group_mean_share
    assert share(np.array([1.0, 1.0, 3.0, 3.0]), np.array([0, 0, 1, 1])) == {
        "groups": 2,
        "rms_left": 0.0,
        "share_removed": 1.0,
    }
    # group means 0 and 3, left [1, -1, -1, 1]: MSE left 1 of (1 + 1 + 4 + 16) / 4 = 5.5
    got = share(np.array([1.0, -1.0, 2.0, 4.0]), np.array([[5, 0], [5, 0], [5, 1], [5, 1]]))
    assert got["groups"] == 2 and got["rms_left"] == pytest.approx(1.0)
    assert got["share_removed"] == pytest.approx(1.0 - 1.0 / 5.5)


def test_copy_in_training_by_hand() -> None:
    """A window has a copy in training when an identical one is validated by another fold."""
    import numpy as np

    copied = _error_breakdown_script().copy_in_training
    groups = np.array([0, 0, 1, 1, 2, 3, 3, 3])
    fold = np.array([0, 1, 0, 0, 1, 0, 0, 1])
    np.testing.assert_array_equal(copied(groups, fold), [1, 1, 0, 0, 0, 1, 1, 1])


def test_cv_error_breakdown_partitions_the_out_of_fold_error(
    study: tuple[Path, dict[str, dict[str, Any]]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """scripts/cv_error_breakdown.py on a finished run: the phases and the preload bands each split the
    windows and the squared error without overlap, the pooled RMSE is that of predictions.npz, and
    predictions that do not match the windows are refused."""
    import numpy as np

    mod = _error_breakdown_script()
    out, _ = study
    doc = mod.breakdown(out, transient_s=4.0)
    with np.load(out / "cv" / "predictions.npz") as f:
        d = f["predicted"].astype(np.float64) - f["measured"].astype(np.float64)
    assert doc["windows"] == d.size and doc["folds"] == 2
    assert doc["all"]["rmse"] == pytest.approx(float(np.sqrt(np.mean(d**2))))
    for part in ("phase", "label_band", "copy_in_training"):
        rows = doc[part].values()
        assert sum(v["n"] for v in rows) == d.size
        assert sum(v["share_sq_error"] for v in rows if v["n"]) == pytest.approx(1.0)
    assert all(doc["phase"][k]["n"] > 0 for k in ("pump-on transient", "steady", "scenario"))
    per_scenario = doc["scenario_phase"]
    assert set(per_scenario) == {"falling_svr", "postural"}
    assert sum(v["n"] for rows in per_scenario.values() for v in rows.values()) == d.size
    # Only windows before the scenario can repeat across a patient's scenario runs.
    pre = doc["phase"]["pump-on transient"]["n"] + doc["phase"]["steady"]["n"]
    assert 0 < doc["copy_in_training"]["copy in training"]["n"] <= pre
    assert doc["group_means"]["run"]["groups"] == 3 * 2 * 2
    assert (
        0.0
        <= doc["group_means"]["patient"]["share_removed"]
        <= doc["group_means"]["run"]["share_removed"]
        <= 1.0
    )

    assert mod.main([str(out), "--transient", "4", "--json", str(tmp_path / "b.json")]) == 0
    printed = capsys.readouterr().out
    assert "scenario falling_svr" in printed and "RMS left" in printed
    assert json.loads((tmp_path / "b.json").read_text())["all"]["n"] == d.size

    bad = tmp_path / "bad"
    shutil.copytree(out, bad)
    with np.load(bad / "cv" / "predictions.npz") as f:
        cut = {k: f[k][:-1] for k in f.files}
    np.savez_compressed(bad / "cv" / "predictions.npz", **cut)
    with pytest.raises(ValueError, match="does not match the windows"):
        mod.breakdown(bad)


def test_label_level_tilts_each_fold_to_the_papers_level(
    study: tuple[Path, dict[str, dict[str, Any]]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """scripts/label_level.py: per fold, the agreement as it is and reweighted to the mean preload
    that the paper's RPC and CV of that fold imply (or to --mean), both the metrics module's."""
    import numpy as np

    from lvadcore.metrics import agreement, tilt_weights

    mod = _script("label_level")
    out, _ = study
    with np.load(out / "cv" / "predictions.npz") as f:
        pred, meas, fold = (np.asarray(f[k], np.float64) for k in ("predicted", "measured", "fold"))
    levels = mod.paper_levels()
    assert sorted(levels) == list(range(1, 11)) and all(5.75 < v < 5.86 for v in levels.values())
    for target in (None, float(np.median(meas))):
        rows = mod.fold_rows(pred, meas, fold.astype(np.int64), target)
        assert [r["fold"] for r in rows] == [1, 2]
        for r in rows:
            k = fold == r["fold"] - 1
            assert r["level"] == (levels[r["fold"]] if target is None else target)
            assert r["as_is"] == agreement(pred[k], meas[k]) and r["n"] == int(k.sum())
            if meas[k].min() < r["level"] < meas[k].max():
                w = tilt_weights(meas[k], r["level"])
                assert r["tilted"] == agreement(pred[k], meas[k], weights=w)
            else:
                assert r["tilted"] is None
    assert (
        mod.main(
            [str(out / "cv" / "predictions.npz"), "--mean", str(target), "--json", str(tmp_path / "l.json")]
        )
        == 0
    )
    assert "at the paper's level" in capsys.readouterr().out
    assert len(json.loads((tmp_path / "l.json").read_text())["folds"]) == 2


def test_input_channel_study_runs_on_a_finished_study(
    study: tuple[Path, dict[str, dict[str, Any]]], tmp_path: Path
) -> None:
    """scripts/input_channel_study.py: the second channel is cut from the run files at the flow
    windows' own samples (rebuilding the flow itself gives the windows back exactly), each variant
    reports finite figures per phase, and a channel outside the list is refused."""
    import numpy as np

    from lvadcore.windows import load_cohort

    mod = _script("input_channel_study")
    out, _ = study
    cfg = load(out / "config.toml")
    data = out / "train_data" / "data"
    w = load_cohort(data, reproduce.window_settings(cfg))
    assert np.array_equal(mod.extra_channel(data, w, "q_p", 200.0), w.x)
    p_ao = mod.extra_channel(data, w, "p_ao", 200.0)
    assert p_ao.shape == w.x.shape and 40.0 < float(p_ao.mean()) < 150.0
    doc_path = tmp_path / "study.json"
    argv = [
        str(out),
        "--iterations",
        "2",
        "--channels",
        "flow",
        "flow+p_ao",
        "--workers",
        "0",
        "--transient",
        "4",
    ]
    assert mod.main([*argv, "--json", str(doc_path)]) == 0
    doc = json.loads(doc_path.read_text())
    assert set(doc["variants"]) == {"flow", "flow+p_ao"}
    for v in doc["variants"].values():
        assert all(_finite(v[k]["rmse"]) for k in ("all", "pump-on transient", "steady", "scenario"))
        assert v["all"]["n"] == sum(v[k]["n"] for k in ("pump-on transient", "steady", "scenario"))
    with pytest.raises(SystemExit):
        mod.main([str(out), "--channels", "flow+p_lv"])


def test_cohort_size_study_runs_on_a_finished_study(
    study: tuple[Path, dict[str, dict[str, Any]]], tmp_path: Path
) -> None:
    """scripts/cohort_size_study.py: the held-out patients are the patient-grouped fold's, adding
    extra patients grows the training set by their windows only, and a cohort of the run's own seed
    or of another timeline is refused."""
    mod = _script("cohort_size_study")
    out, _ = study
    extra = tmp_path / "extra"
    reproduce._train_data(tiny(train_cohort={"seed": 77, "patients": 2}), out, extra, progress=False)
    doc_path = tmp_path / "size.json"
    argv = [str(out), "--extra", str(extra / "data"), "--add", "0", "2", "--iterations", "2"]
    assert mod.main([*argv, "--workers", "0", "--json", str(doc_path)]) == 0
    doc = json.loads(doc_path.read_text())
    base, more = doc["variants"]
    assert (base["add"], more["add"]) == (0, 2)
    assert more["train_patients"] == base["train_patients"] + 2
    assert more["train_windows"] > base["train_windows"]
    assert all(_finite(v["validation"]["all"]["rmse"]) for v in doc["variants"])
    _, w, _, tr, va = mod.split(out, extra / "data", 1)
    assert not set(w.patient_id[tr]) & set(w.patient_id[va])
    with pytest.raises(ValueError, match="seed"):
        mod._check_extra(out, out / "train_data" / "data")
    other = tmp_path / "other"
    reproduce._train_data(
        tiny(train_cohort={"seed": 78, "patients": 2}, protocol={"t_end": 24.0}), out, other, progress=False
    )
    with pytest.raises(ValueError, match="protocol"):
        mod._check_extra(out, other / "data")


def test_network_width_scales_the_convolutions(tmp_path: Path) -> None:
    """`[network] width` multiplies Fig. 3's filter counts; the default 1 is the paper's network."""
    from lvadcore.model import CnnConfig

    assert reproduce.network(defaults()) == CnnConfig()
    path = tmp_path / "wide.toml"
    path.write_text("[network]\nwidth = 2\n")
    wide = reproduce.network(load(path))
    assert [c.filters for c in wide.convs] == [2 * c.filters for c in CnnConfig().convs]
    assert wide.fc == CnnConfig().fc


def test_report_intro_names_the_output_recalibration() -> None:
    from lvadcore import reproduce_config, reproduce_report

    cfg = reproduce_config.defaults()
    assert cfg["training"]["recalibrate_output"] is True  # the reproduction's default
    t3 = {"mode": "random", "folds": [{}, {}, {}], "windows": 100}
    cfg["training"]["recalibrate_output"] = False
    assert "recalibrated" not in reproduce_report._intro(cfg, t3)
    cfg["training"]["recalibrate_output"] = True
    intro = reproduce_report._intro(cfg, t3)
    batch = cfg["training"]["batch_size"]
    assert (
        f"iterations at batch {batch}, each network's output recalibrated on its training windows (kept as "
        "trained where the fitted slope is outside 0.5-2)." in intro
    )


def test_the_single_design_reaches_the_training_data_and_its_fingerprints(tmp_path: Path) -> None:
    """`[train_cohort] design = "single"` generates one run per patient and changes the fingerprint
    of the training data and what is built on it; "crossed", the default, fingerprints as a config
    written before the key existed, so such a reproduction resumes without running again."""
    from lvadcore import reproduce_report
    from lvadcore.dataset import open_dataset

    crossed, single = tiny(), tiny(train_cohort={"design": "single"})
    assert crossed["train_cohort"]["design"] == "crossed"
    before = {k: dict(v) for k, v in crossed.items()}
    del before["train_cohort"]["design"]
    fa, fb, fc = _stage_prints(crossed, before, single)
    assert fa == fb
    assert [fa[s] == fc[s] for s in reproduce.STAGES] == [False, False, False, False, True, False]
    reproduce._train_data(single, tmp_path, tmp_path / "train_data", False)
    runs = open_dataset(tmp_path / "train_data" / "data").runs
    assert list(runs["patient_id"]) == [0, 1, 2]
    assert list(zip(runs["scenario"], runs["speed_rpm"], strict=True)) == [
        ("falling_svr", 2600.0),
        ("falling_svr", 3000.0),
        ("postural", 2600.0),
    ]
    t3 = {"mode": "patient", "folds": [{}, {}], "windows": 10}
    assert "3 patients, one each of the 2 scenarios x 2 speeds conditions" in reproduce_report._intro(
        single, t3
    )
    assert "3 patients x 2 scenarios x 2 speeds" in reproduce_report._intro(crossed, t3)


def test_the_report_counts_the_patients_whose_start_the_tuning_forces() -> None:
    from lvadcore import reproduce_report

    patients = [
        {"target_preload": 5.0, "box_safe": True},
        {"target_preload": 22.0, "box_safe": True},  # a safe speed exists, the tie-break chose another
        {"target_preload": 25.0, "box_safe": False},
        {"target_preload": -1.0, "box_safe": False},
        {"target_preload": 20.0, "box_safe": True},  # on the threshold: not congested
    ]
    t = reproduce_report._tuning(patients)
    assert t == {"patients": 5, "target_outside": 3, "box_unsafe": 2}
    (note,) = reproduce_report._tuning_note(t)
    assert "Of the 5 test patients, 3 start the controller with a target outside 0-20 mmHg, and 2" in note[1]
    # Results of an evaluation written before box_safe existed: no count, no paragraph.
    old = reproduce_report._tuning([{"target_preload": 5.0}])
    assert old["box_unsafe"] is None and reproduce_report._tuning_note(old) == []
    assert reproduce_report._tuning_note(reproduce_report._tuning([])) == []
