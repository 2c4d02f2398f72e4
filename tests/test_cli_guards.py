"""What users of the command line rely on: export writes only checked files, into a directory too and with
nothing left behind; model-info compares with the paper only at the paper's size and prints a checkpoint's
metrics readably; bad input gives one exact line; demo and compare give the same results for the same seed
and any number of workers."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from frontends.checkpoint import save_checkpoint  # noqa: E402
from frontends.filter_attention import FilterAttentionNet  # noqa: E402
from mono_ssl.cli import build_parser, main  # noqa: E402
from mono_ssl.paths import configs_dir  # noqa: E402

#: The training config ``tiny``'s network (2,660 parameters): fast to export.
TINY = {"channels": 8, "n_blocks": 1, "n_heads": 2, "att_channels": 2, "gru_hidden": 8}
SECONDS_MESSAGE = "--seconds must be from 0.032 s (one 512-sample STFT frame) to 60 s, got {}"

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def files_under(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())


@pytest.fixture
def tiny_checkpoint(tmp_path) -> Path:
    torch.manual_seed(0)
    return save_checkpoint(tmp_path / "ckpt" / "tiny.pt", FilterAttentionNet(**TINY).eval(),
                           extra={"epoch": 7, "metrics": {"val_mae": 0.61234, "test": {"sim1": {
                               "n": 1000, "mae": 0.6327, "bins": [{"lo": 0.0, "hi": 1.0, "n": 170, "mae": 0.293},
                                                                  {"lo": 1.0, "hi": 2.0, "n": 173, "mae": 0.5731}]}}}})


@pytest.fixture
def in_tmp(tmp_path, monkeypatch) -> Path:
    """Run in an empty working directory, so that a file left in it is seen."""
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    return work


# -------------------------------------------------------------------------------------------- export
def test_export_into_an_existing_directory_writes_the_default_name_there(capsys, tiny_checkpoint, in_tmp):
    (in_tmp / "models").mkdir()
    code, out, err = run_cli(capsys, "export", "--format", "torchscript", "--checkpoint", str(tiny_checkpoint),
                             "--out", "models")
    assert (code, err) == (0, "")
    assert files_under(in_tmp) == ["models/tiny.torchscript.pt"]
    size = (in_tmp / "models" / "tiny.torchscript.pt").stat().st_size
    assert out == (f"wrote models/tiny.torchscript.pt (torchscript, FusedFilterAttentionNet from {tiny_checkpoint}, "
                   f"{size / 1e3:.0f} kB)\n")
    scripted = torch.jit.load(str(in_tmp / "models" / "tiny.torchscript.pt"))
    assert scripted(torch.randn(2, 3200)).shape == (2,)


def test_export_into_a_new_directory_named_with_a_trailing_slash(capsys, tiny_checkpoint, in_tmp):
    code, _, err = run_cli(capsys, "export", "--format", "onnx", "--checkpoint", str(tiny_checkpoint),
                           "--out", "exports/robot/")
    assert (code, err) == (0, "")
    assert files_under(in_tmp) == ["exports/robot/tiny.onnx"]


@pytest.mark.parametrize(("out", "message"), [
    ("{ckpt}", "--out {ckpt} is the checkpoint being exported; choose another file name"),
    ("{ckpt_dir}", "--out {ckpt_dir}/tiny.torchscript.pt is a directory, not a file name"),
    ("afile/model.pt", "cannot write afile/model.pt: afile is a file, not a directory"),
])
def test_export_refuses_an_output_it_cannot_write(capsys, tiny_checkpoint, in_tmp, out, message):
    (in_tmp / "afile").write_text("x")
    (tiny_checkpoint.parent / "tiny.torchscript.pt").mkdir()  # where --out <checkpoint folder> would write
    names = {"ckpt": tiny_checkpoint, "ckpt_dir": tiny_checkpoint.parent}
    before = files_under(in_tmp.parent)
    code, _, err = run_cli(capsys, "export", "--format", "torchscript", "--checkpoint", str(tiny_checkpoint),
                           "--out", out.format(**names))
    assert (code, err) == (1, f"mono-ssl export: error: {message.format(**names)}\n")
    assert files_under(in_tmp.parent) == before


def shifted_torchscript(monkeypatch) -> dict[str, float]:
    """Make the reloaded TorchScript module give the model's ranges plus ``shift["m"]`` metres."""
    shift = {"m": 0.0}
    real_load = torch.jit.load

    def load(*args, **kwargs):
        module = real_load(*args, **kwargs)
        return lambda audio: module(audio) + shift["m"]

    monkeypatch.setattr(torch.jit, "load", load)
    return shift


def shifted_onnxruntime(monkeypatch) -> dict[str, float]:
    """Make onnxruntime's sessions give the graph's ranges plus ``shift["m"]`` metres."""
    ort = pytest.importorskip("onnxruntime")
    shift = {"m": 0.0}

    class Shifted(ort.InferenceSession):
        def run(self, *args, **kwargs):
            return [y + shift["m"] for y in super().run(*args, **kwargs)]

    monkeypatch.setattr(ort, "InferenceSession", Shifted)
    return shift


@pytest.mark.parametrize(("fmt", "shifted_runner", "what"), [
    ("torchscript", shifted_torchscript, "the TorchScript module"),
    ("onnx", shifted_onnxruntime, "the ONNX graph under onnxruntime"),
])
def test_export_refuses_a_file_whose_ranges_differ_from_the_model(capsys, tiny_checkpoint, in_tmp, monkeypatch,
                                                                  fmt, shifted_runner, what):
    shift = shifted_runner(monkeypatch)
    shift["m"] = 5e-4
    code, out, err = run_cli(capsys, "export", "--format", fmt, "--checkpoint", str(tiny_checkpoint),
                             "--out", "models/m")
    assert (code, out) == (1, "")
    assert err == f"mono-ssl export: error: {what} differs from the model by 0.0005 m; not written\n"
    assert files_under(in_tmp) == []  # neither the file nor its temporary copy
    # Within the tolerance of 1e-4 m the file is written.
    shift["m"] = 5e-5
    assert run_cli(capsys, "export", "--format", fmt, "--checkpoint", str(tiny_checkpoint), "--out", "models/m")[0] == 0
    assert files_under(in_tmp) == ["models/m"]


def test_a_failing_check_leaves_no_temporary_file(tiny_checkpoint, in_tmp, monkeypatch):
    def broken_load(*args, **kwargs):
        raise RuntimeError("the reload failed")

    monkeypatch.setattr(torch.jit, "load", broken_load)
    with pytest.raises(RuntimeError, match="the reload failed"):
        main(["export", "--format", "torchscript", "--checkpoint", str(tiny_checkpoint), "--out", "m.pt"])
    assert files_under(in_tmp) == []


@pytest.mark.parametrize("value", ["0.01", "0", "-1", "nan", "inf", "61"])
def test_export_and_model_info_refuse_a_bad_segment_length(capsys, tiny_checkpoint, in_tmp, value):
    expected = SECONDS_MESSAGE.format(float(value))
    for command in (["export", "--format", "onnx", "--checkpoint", str(tiny_checkpoint), "--out", "m.onnx"],
                    ["model-info", "--checkpoint", str(tiny_checkpoint)], ["model-info"]):
        code, out, err = run_cli(capsys, *command, "--seconds", value)
        assert (code, out, err) == (1, "", f"mono-ssl {command[0]}: error: {expected}\n")
    assert files_under(in_tmp) == []


@pytest.mark.parametrize("command", ["export", "model-info"])
def test_a_segment_length_that_is_not_a_number_is_a_usage_error(capsys, command):
    extra = ["--format", "onnx", "--out", "m.onnx"] if command == "export" else []
    with pytest.raises(SystemExit) as exit_info:
        main([command, *extra, "--seconds", "abc"])
    assert exit_info.value.code == 2
    assert capsys.readouterr().err.endswith(f"mono-ssl {command}: error: argument --seconds: "
                                            f"invalid float value: 'abc'\n")


@pytest.mark.parametrize(("make", "message"), [
    (lambda p: p.write_text("not a model"), "checkpoint {p} is not a torch checkpoint (no zip archive header; "
                                            "a text file, a legacy pickle or another format)"),
    (lambda p: p.write_bytes(b""), "checkpoint {p} is empty"),
    (lambda p: None, "checkpoint {p} not found"),
])
def test_export_reports_a_bad_checkpoint_in_one_line(capsys, in_tmp, make, message):
    bad = in_tmp / "bad.pt"
    make(bad)
    code, out, err = run_cli(capsys, "export", "--format", "torchscript", "--checkpoint", str(bad), "--out", "m.pt")
    assert (code, out, err) == (1, "", f"mono-ssl export: error: {message.format(p=bad)}\n")
    assert not (in_tmp / "m.pt").exists() and not (in_tmp / ".m.pt.tmp").exists()


# ---------------------------------------------------------------------------------------- model-info
def test_model_info_compares_only_the_papers_network_with_the_paper(capsys, tiny_checkpoint, tmp_path):
    code, out, _ = run_cli(capsys, "model-info", "--checkpoint", str(tiny_checkpoint))
    assert code == 0
    lines = out.splitlines()
    assert not any("paper" in line for line in lines[4:]) and "%" not in out  # no figure of the 43k network
    assert lines[1:5] == [
        "size             not the paper's 43k-parameter network, so not compared with the paper:",
        "                 channels 8 (paper: 32), n_blocks 1 (paper: 4), n_heads 2 (paper: 4), att_channels 2 "
        "(paper: 4),",
        "                 gru_hidden 8 (paper: 32)",
        "parameters       2,660 trainable",
    ]
    paper = save_checkpoint(tmp_path / "paper.pt", FilterAttentionNet().eval())
    code, out, _ = run_cli(capsys, "model-info", "--checkpoint", str(paper))
    assert code == 0 and "size " not in out
    assert "parameters       42,911 trainable  (paper: 43k, -0.2%)" in out


def test_model_info_prints_a_checkpoints_metrics_as_aligned_sections(capsys, tiny_checkpoint):
    code, out, _ = run_cli(capsys, "model-info", "--checkpoint", str(tiny_checkpoint))
    assert code == 0
    assert out.split("sigma            no calibration (front-ends use a constant fallback)\n")[1] == (
        "epoch            7\n"
        "metrics\n"
        "  val_mae        0.6123\n"
        "  test\n"
        "    sim1\n"
        "      n          1000\n"
        "      mae        0.6327\n"
        "      bins\n"
        "        lo  hi    n     mae\n"
        "         0   1  170   0.293\n"
        "         1   2  173  0.5731\n"
    )
    assert max(len(line) for line in out.splitlines()[1:]) <= 120  # the first names the checkpoint


# ----------------------------------------------------------------------------- other bad input
def test_bare_mono_ssl_prints_its_help_and_exits_2(capsys):
    code, out, err = run_cli(capsys)
    assert (code, err) == (2, "")
    assert out == build_parser().format_help()
    assert out.startswith("usage: mono-ssl [-h] [--version] COMMAND ...\n")
    for command in ("demo", "localize", "compare", "export", "model-info", "compare-frontends"):
        assert f"\n    {command} " in out or f"\n    {command}\n" in out
    assert out.endswith("Run 'mono-ssl COMMAND --help' for the options of a command.\n")


@pytest.mark.parametrize(("args", "message"), [
    (["--config", "nope"], "config 'nope' not found (not a file, and not one of the shipped train configs: "
                           + ", ".join(sorted(p.stem for p in (configs_dir() / "train").glob("*.yaml"))) + ")"),
    (["--config", "tiny", "--epochs", "0"], "--epochs must be > 0, got 0"),
    (["--config", "tiny", "--epochs", "-3"], "--epochs must be > 0, got -3"),
    (["--config", "tiny", "--device", "tpu"], "--device must be cpu or cuda, got 'tpu'"),
    (["--config", "tiny", "--out", "afile"], "--out afile: is a file, not a directory"),
    (["--config", "tiny", "--out", "runs", "--resume"],
     "--resume: no checkpoint to resume from at runs/filter_attention/last.pt"),
])
def test_compare_frontends_bad_arguments(capsys, in_tmp, args, message):
    (in_tmp / "afile").write_text("x")
    code, out, err = run_cli(capsys, "compare-frontends", *args, "--quiet")
    assert (code, out, err) == (1, "", f"mono-ssl compare-frontends: error: {message}\n")
    assert files_under(in_tmp) == ["afile"]


def test_compare_frontends_needs_a_config(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["compare-frontends"])
    assert exit_info.value.code == 2
    assert capsys.readouterr().err.endswith(
        "mono-ssl compare-frontends: error: the following arguments are required: --config\n")


# ------------------------------------------------------------------------------------- determinism
#: Results that are wall-clock measurements, not estimates: they differ between identical runs.
WALL_CLOCK = {"timing", "frontend_seconds", "update_cost_us", "update_cost_max_us", "rtf", "frontend_ms_per_segment"}


def without_wall_clock(value):
    if isinstance(value, dict):
        return {k: without_wall_clock(v) for k, v in value.items() if k not in WALL_CLOCK}
    if isinstance(value, list):
        return [without_wall_clock(v) for v in value]
    return value


def demo_results(out: Path) -> tuple[dict, str]:
    results = json.loads((out / "results.json").read_text())
    assert {"final_position", "final_error_m", "final_sigma_m"} <= set(results["backends"]["ekf"])
    return without_wall_clock(results), (out / "estimates.csv").read_text()


@pytest.mark.slow
def test_demo_gives_the_same_results_for_the_same_seed(capsys, tmp_path):
    assert main(["demo", "--config", "demo_tiny", "--out", str(tmp_path / "a")]) == 0
    assert main(["demo", "--config", "demo_tiny", "--out", str(tmp_path / "b")]) == 0
    first = demo_results(tmp_path / "a")
    assert demo_results(tmp_path / "b") == first
    # The comparison sees the seed: another front-end noise seed gives other estimates.
    text = (configs_dir() / "demo_tiny.yaml").read_text()
    assert text.count("  seed: 0\n") == 1
    (tmp_path / "seed1.yaml").write_text(text.replace("  seed: 0\n", "  seed: 1\n"))
    assert main(["demo", "--config", str(tmp_path / "seed1.yaml"), "--out", str(tmp_path / "c")]) == 0
    other = demo_results(tmp_path / "c")
    assert other[1] != first[1]
    assert other[0]["backends"]["ekf"]["final_position"] != first[0]["backends"]["ekf"]["final_position"]


COMPARE_CONFIG = """\
rooms:
  - {dim: [5.9, 6.9, 2.9], rt60: 0.6}
frame_origin: [2.9, 2.0, 0.0]
sources: {A: [2.0, 2.5]}
source_height: 1.2
microphone: {offset: [0.0, 0.0], height: 1.5}
trajectories:
  half: {type: circle, radius: 1.0, speed: 0.4, laps: 0.5}
seeds: [0, 1]
windows: [0.2]
audio: {fs: 16000, snr_db: 30.0, update_interval: 0.1}
pipeline: {hop: 0.1}
frontend: {type: oracle, noise_std: 0.1}
backends: {ekf: ekf, isam2: isam2}
scoring: {radius: 0.5}
"""


def compare_results(out: Path) -> tuple[list[dict], list[str]]:
    with open(out / "runs.csv") as fh:
        rows = [without_wall_clock(row) for row in csv.DictReader(fh)]
    tables = [line for line in (out / "summary.md").read_text().splitlines() if line.startswith("|")]
    return rows, tables


@pytest.mark.slow
def test_compare_gives_the_same_results_for_the_same_seed_on_any_number_of_workers(capsys, tmp_path):
    config = tmp_path / "cmp.yaml"
    config.write_text(COMPARE_CONFIG)
    results = []
    for name, workers in (("a", "1"), ("b", "1"), ("c", "2")):
        assert main(["compare", "--config", str(config), "--out", str(tmp_path / name), "--workers", workers]) == 0
        results.append(compare_results(tmp_path / name))
    rows, tables = results[0]
    assert [(r["seed"], r["backend"]) for r in rows] == [("0", "ekf"), ("0", "isam2"), ("1", "ekf"), ("1", "isam2")]
    assert rows[0]["final_x"] != rows[2]["final_x"]  # the seeds give different noise
    assert len(tables) >= 4
    assert results[1] == results[0]
    assert results[2] == results[0]
