"""Never delete what navcot did not write (issue 24, data loss).

Every folder output (build-sft --hf-dataset, init-model, finetune, export, report, data synthetic) is
built beside its target and swapped in; an existing folder is replaced only when it is empty, or when
navcot made it (its `.navcot` marker lists the files it wrote) and --overwrite is given. `.`, `..`,
the current folder, a folder above an input and the data folder (or a folder of it holding its files)
are refused in one line before anything loads. Each case runs inside a temporary tree (the current
folder moved into it for `.` and `..`) and checks that every file there is byte-identical afterwards.

Whole-file outputs are locked for the command like the appending ones: a second navcot process on
the same output fails at once (two real processes).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

SRC = str(Path(__file__).resolve().parents[2] / "src")


def _tree(root: Path) -> dict[str, str]:
    """Every file and folder under root: a file by its bytes' hash, a folder as 'dir'."""
    return {
        str(p.relative_to(root)): (hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir")
        for p in sorted(root.rglob("*"))
    }


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """A synthetic world, an SFT file, oracle predictions and their reasoning, made once."""
    from navcot_cli.datasets.synthetic import make_synthetic_world
    from navcot_cli.models.backends.fake import FakeBackend
    from navcot_cli.navigation.loop import run_rollout
    from navcot_cli.navigation.rollout import RolloutConfig
    from navcot_cli.training.build_sft import BuildSFTConfig, build_sft

    root = tmp_path_factory.mktemp("made")
    make_synthetic_world(root / "world", scans=3, train_paths=2, val_paths=3)
    build_sft(root / "world", root / "sft.jsonl", BuildSFTConfig(split="train", tasks=("dap",), quiet=True))
    run_rollout(
        root / "world",
        root / "preds.json",
        RolloutConfig(limit=2, quiet=True, max_moves=3),
        FakeBackend(respond=lambda p: "Action: B.", pick=lambda p, ls: ls[-1]),
        reasoning=root / "steps.jsonl",
    )
    return root


@pytest.fixture()
def tree(made, tmp_path, monkeypatch):
    """A user's project folder: the data folder d/, inputs in in/, a work folder in/sub, and files of the
    user's own everywhere; the current folder is the tree's root."""
    root = tmp_path / "project"
    shutil.copytree(made / "world", root / "d")
    (root / "in" / "sub").mkdir(parents=True)
    for name in ("sft.jsonl", "preds.json", "steps.jsonl"):
        shutil.copy(made / name, root / "in" / name)
    shutil.copy(made / "sft.jsonl", root / "in" / "sub" / "sft.jsonl")
    (root / "notes.txt").write_text("my notes\n")
    (root / "in" / "sub" / "thesis.tex").write_text("\\documentclass{article}\n")
    (root / "mine").mkdir()
    (root / "mine" / "results.csv").write_text("a,b\n1,2\n")
    (root / "model").mkdir()  # a model folder: check_model needs config.json; never loaded (refused first)
    (root / "model" / "config.json").write_text('{"model_type": "llama"}\n')
    (root / "empty").mkdir()
    monkeypatch.chdir(root)
    monkeypatch.setenv("NAVCOT_LOCK_DIR", str(tmp_path / "locks"))
    return SimpleNamespace(
        root=root,
        sft=root / "in" / "sft.jsonl",
        preds=root / "in" / "preds.json",
        steps=root / "in" / "steps.jsonl",
        data=root / "d",
    )


def _refused(navcot, root: Path, *args, needle: str, cwd: Path | None = None) -> str:
    """Run navcot ARGS (from `cwd`), expect a one-line refusal containing `needle`, and the tree untouched."""
    before = _tree(root)
    old = Path.cwd()
    if cwd is not None:
        os.chdir(cwd)
    try:
        r = navcot(*args)
    finally:
        os.chdir(old)
    lines = r.err.strip().splitlines()
    assert r.code != 0, (r.out, r.err)
    assert len(lines) == 1 and lines[0].startswith("Error: ") and "Traceback" not in r.err, r.err
    assert needle in lines[0], lines[0]
    assert _tree(root) == before, "a file was removed, changed or created"
    return lines[0]


# ---------------------------------------------------------------- build-sft --hf-dataset


def test_hf_dataset_dot_leaves_the_current_folder(navcot, tree):
    """It used to empty the current folder (then fail `Error: .: Invalid argument`)."""
    line = _refused(
        navcot,
        tree.root,
        "build-sft",
        "--data-dir",
        "d",
        "--split",
        "train",
        "--tasks",
        "dap",
        "--out",
        "sft_out.jsonl",
        "--hf-dataset",
        ".",
        needle="--hf-dataset .: is the current folder",
    )
    assert "choose a new folder" in line


def test_hf_dataset_onto_the_data_folders_splits(navcot, tree):
    """`--hf-dataset d/R2R` used to delete the R2R splits of the very data folder the command reads."""
    _refused(
        navcot,
        tree.root,
        "build-sft",
        "--data-dir",
        "d",
        "--split",
        "train",
        "--tasks",
        "dap",
        "--out",
        "sft_out.jsonl",
        "--hf-dataset",
        "d/R2R",
        needle="--hf-dataset d/R2R: holds d/R2R/R2R_",
    )
    _refused(
        navcot,
        tree.root,
        "build-sft",
        "--data-dir",
        "d",
        "--split",
        "train",
        "--tasks",
        "dap",
        "--out",
        "sft_out.jsonl",
        "--hf-dataset",
        "d",
        needle="--hf-dataset d: is the data folder d",
    )


def test_hf_dataset_onto_user_files_or_its_own_out(navcot, tree):
    base = ("build-sft", "--data-dir", "d", "--split", "train", "--tasks", "dap")
    _refused(
        navcot,
        tree.root,
        *base,
        "--out",
        "sft_out.jsonl",
        "--hf-dataset",
        "mine",
        needle="--hf-dataset mine: holds files navcot did not write (results.csv)",
    )
    _refused(
        navcot,
        tree.root,
        *base,
        "--out",
        "ds/sft_out.jsonl",
        "--hf-dataset",
        "ds",
        needle="--hf-dataset ds: holds --out ds/sft_out.jsonl, another output of this command",
    )


# ---------------------------------------------------------------- init-model --out


def test_init_model_into_a_folder_of_user_files(navcot, tree):
    """It used to delete the user's files already in --out."""
    _refused(
        navcot,
        tree.root,
        "init-model",
        "--sft",
        tree.sft,
        "--out",
        "mine",
        "--size",
        "tiny",
        "--bench-steps",
        "0",
        needle="--out mine: holds files navcot did not write (results.csv)",
    )


def test_init_model_out_dotdot_from_a_subfolder(navcot, tree):
    """`--out ..` from in/sub used to wipe in/, the command's own --sft input with it."""
    _refused(
        navcot,
        tree.root,
        "init-model",
        "--sft",
        "sft.jsonl",
        "--out",
        "..",
        "--size",
        "tiny",
        "--bench-steps",
        "0",
        needle="--out ..: is a folder above the current one",
        cwd=tree.root / "in" / "sub",
    )
    _refused(
        navcot,
        tree.root,
        "init-model",
        "--sft",
        "in/sub/sft.jsonl",
        "--out",
        ".",
        "--size",
        "tiny",
        "--bench-steps",
        "0",
        needle="--out .: is the current folder",
    )


def test_init_model_out_above_its_input(navcot, tree):
    _refused(
        navcot,
        tree.root,
        "init-model",
        "--sft",
        "in/sub/sft.jsonl",
        "--out",
        "in",
        "--size",
        "tiny",
        "--bench-steps",
        "0",
        needle="--out in: holds in/sub/sft.jsonl, an input of this command",
    )


# ---------------------------------------------------------------- every other folder output


def test_every_folder_output_refuses_user_files_and_the_current_folder(navcot, tree):
    for out, needle in (
        ("mine", "--out mine: holds files navcot did not write (results.csv)"),
        (".", "--out .: is the current folder"),
        ("..", "--out ..: is a folder above"),
    ):
        _refused(navcot, tree.root, "finetune", "--model", "model", "--train", tree.sft, "--out", out, needle=needle)
        _refused(navcot, tree.root, "export", "model", "--out", out, needle=needle)
        _refused(
            navcot,
            tree.root,
            "report",
            tree.preds,
            "--reasoning",
            tree.steps,
            "--data-dir",
            "d",
            "--out",
            out,
            needle=needle,
        )
        _refused(navcot, tree.root, "data", "synthetic", "--out", out, needle=needle)
    _refused(
        navcot,
        tree.root,
        "report",
        tree.preds,
        "--reasoning",
        tree.steps,
        "--data-dir",
        "d",
        "--out",
        "d/R2R",
        needle="--out d/R2R: holds d/R2R/R2R_",
    )
    _refused(
        navcot,
        tree.root,
        "report",
        tree.preds,
        "--reasoning",
        tree.steps,
        "--data-dir",
        "d",
        "--out",
        ".",
        needle="--out .: is the current folder",
        cwd=tree.data,
    )
    _refused(
        navcot, tree.root, "finetune", "--model", "model", "--train", tree.sft, "--out", "in", needle="--out in: holds"
    )


def test_a_navcot_folder_is_replaced_only_with_overwrite(navcot, tree):
    """An empty folder may be used; a navcot-made one needs --overwrite; one with a file navcot did not
    write is never replaced, --overwrite or not."""
    small = ("--scans", "3", "--train-paths", "1", "--val-paths", "1")
    r = navcot("data", "synthetic", "--out", "empty", *small)
    assert r.code == 0, r.err
    assert (tree.root / "empty" / "R2R" / "R2R_train.json").is_file() and (tree.root / "empty" / ".navcot").is_file()
    line = _refused(
        navcot,
        tree.root,
        "data",
        "synthetic",
        "--out",
        "empty",
        *small,
        "--seed",
        "1",
        needle="--out empty: holds an earlier navcot output",
    )
    assert "--overwrite" in line
    r = navcot("data", "synthetic", "--out", "empty", *small, "--seed", "1", "--overwrite")
    assert r.code == 0, r.err
    assert "x0001" in (tree.root / "empty" / "connectivity" / "scans.txt").read_text()
    assert not [p for p in tree.root.iterdir() if ".navcot." in p.name]  # no temp or old folder left
    (tree.root / "empty" / "my_split.json").write_text("[]\n")
    _refused(
        navcot,
        tree.root,
        "data",
        "synthetic",
        "--out",
        "empty",
        *small,
        "--overwrite",
        needle="--out empty: holds my_split.json, which navcot did not write",
    )


def test_init_model_and_report_overwrite_their_own_folder(navcot, tree):
    args = ("init-model", "--sft", tree.sft, "--out", "m", "--size", "tiny", "--bench-steps", "0")
    assert navcot(*args).code == 0
    _refused(navcot, tree.root, *args, needle="--out m: holds an earlier navcot output; pass --overwrite")
    r = navcot(*args, "--overwrite", "--seed", "1")
    assert r.code == 0, r.err
    assert (tree.root / "m" / "config.json").is_file()
    rep = ("report", tree.preds, "--reasoning", tree.steps, "--data-dir", "d", "--out", "rep", "--quiet")
    r = navcot(*rep)
    assert r.code == 0, r.err
    _refused(navcot, tree.root, *rep, needle="--out rep: holds an earlier navcot output; pass --overwrite")
    assert navcot(*rep, "--overwrite").code == 0
    assert (tree.root / "rep" / "report.html").is_file()


def test_finetune_replaces_its_run_only_with_overwrite(navcot, made, tree):
    """A finished run needs --overwrite (trained beside, swapped in at the end); --resume continues a run
    in place; a run folder holding a file navcot did not write is never replaced."""
    pytest.importorskip("torch")
    from navcot_cli.models.weights.tiny import make_tiny_llama

    texts = [json.loads(x)["prompt"] + json.loads(x)["completion"] for x in tree.sft.read_text().splitlines()]
    base = make_tiny_llama(
        tree.root / "base", texts, vocab_size=300, hidden_size=32, num_layers=1, num_heads=2, intermediate_size=64
    )
    args = (
        "finetune",
        "--model",
        base,
        "--train",
        tree.sft,
        "--out",
        "ft",
        "--max-steps",
        "1",
        "--global-batch",
        "2",
        "--micro-batch",
        "2",
        "--quiet",
        "--json",
    )
    r = navcot(*args)
    assert r.code == 0, r.err
    card = (tree.root / "ft" / "run_card.json").read_bytes()
    _refused(
        navcot, tree.root, *args, "--seed", "1", needle="--out ft: holds an earlier navcot output; pass --overwrite"
    )
    _refused(navcot, tree.root, *args, "--resume", "--overwrite", needle="not both")
    r = navcot(*args, "--seed", "1", "--overwrite")
    assert r.code == 0, r.err
    assert (tree.root / "ft" / "run_card.json").read_bytes() != card
    assert json.loads((tree.root / "ft" / "run_card.json").read_text())["config"]["seed"] == 1
    assert not [p for p in tree.root.iterdir() if ".navcot." in p.name]
    (tree.root / "ft" / "my_eval.txt").write_text("kept\n")
    _refused(navcot, tree.root, *args, "--overwrite", needle="--out ft: holds my_eval.txt, which navcot did not write")


# ---------------------------------------------------------------- whole-file outputs and stages (issue 39)


def test_a_whole_file_output_replaces_only_what_its_stage_wrote(navcot, tree):
    """A file at --out is replaced only when this stage wrote it (the run card beside it says so): a user's
    notes or another stage's output (an LLM's landmarks) is refused in one line, and --overwrite replaces it."""
    small = ("--data-dir", "d", "--split", "val_unseen")
    sft = ("build-sft", *small, "--tasks", "dap")
    for args, flag in (
        (sft, "--out"),
        (("data", "oracle", *small), "--out"),
        (("data", "random-walk", *small), "--out"),
        (("rollout", *small, "--model", "model"), "--out"),
        (("merge-rollouts", tree.preds), "--out"),
    ):
        line = _refused(navcot, tree.root, *args, flag, "notes.txt", needle=f"{flag} notes.txt: ")
        assert "no settings card" in line and "--overwrite" in line, line
    line = _refused(
        navcot, tree.root, "score", tree.preds, *small, "--per-episode", "notes.txt", needle="--per-episode notes.txt"
    )
    assert "--overwrite" in line
    # another stage's output, named in the refusal
    assert navcot("extract-landmarks", *small, "--out", "same.jsonl", "--quiet").code == 0
    line = _refused(navcot, tree.root, *sft, "--out", "same.jsonl", needle="--out same.jsonl: ")
    assert "extract-landmarks" in line and "--overwrite" in line, line
    # its own output is replaced as before, and --overwrite replaces the others
    assert navcot(*sft, "--out", "mine.jsonl").code == 0
    assert navcot(*sft, "--out", "mine.jsonl", "--seed", "1").code == 0
    r = navcot(*sft, "--out", "notes.txt", "--overwrite")
    assert r.code == 0, r.err
    assert (tree.root / "notes.txt").read_text().startswith("{")
    assert navcot(*sft, "--out", "notes.txt").code == 0  # build-sft's now
    assert navcot("data", "oracle", *small, "--out", "o.json").code == 0
    assert navcot("data", "oracle", *small, "--out", "o.json", "--turns").code == 0
    _refused(navcot, tree.root, *sft, "--out", "o.json", needle="data oracle")
    (tree.root / "e.json").write_text("")
    assert navcot("data", "oracle", *small, "--out", "e.json").code == 0  # an empty file holds nothing to lose


def test_predictions_are_their_work_files_stage(tmp_path):
    """Rollout's predictions are written whole from OUT.episodes.jsonl: its card names their writer, so the
    predictions of a navcot from before these cards still resume (no --overwrite, which would start again)."""
    from navcot_cli.files.guard import written_by

    preds = tmp_path / "preds.json"
    preds.write_text("[]\n")
    assert written_by(preds) is None
    (tmp_path / "preds.json.episodes.jsonl.run.json").write_text('{"settings": {"stage": "rollout"}}')
    assert written_by(preds) == "rollout"
    launched = tmp_path / "L.json"  # `accelerate launch`: each rank's work file is L.rankRofN.json.episodes.jsonl
    launched.write_text("[]\n")
    (tmp_path / "L.rank1of2.json.episodes.jsonl.run.json").write_text('{"settings": {"stage": "rollout"}}')
    assert written_by(launched) == "rollout"
    (tmp_path / "deep.json").write_text("[]\n")
    (tmp_path / "deep.json.run.json").write_text("[" * 100_000)
    assert written_by(tmp_path / "deep.json") is None  # a card nested past the stack is no card, not a traceback


def test_overwrite_replaces_only_a_folder_of_the_same_stage(navcot, tree):
    """--overwrite of one stage never replaces another stage's folder (a model, a finetune run)."""
    pytest.importorskip("torch")
    init = ("init-model", "--sft", tree.sft, "--size", "tiny", "--bench-steps", "0")
    assert navcot(*init, "--out", "m").code == 0
    small = ("--scans", "3", "--train-paths", "1", "--val-paths", "1")
    line = _refused(navcot, tree.root, "data", "synthetic", "--out", "m", *small, "--overwrite", needle="--out m: ")
    assert "init-model" in line and "data synthetic" in line, line
    rep = ("report", tree.preds, "--reasoning", tree.steps, "--data-dir", "d", "--quiet", "--overwrite")
    _refused(navcot, tree.root, *rep, "--out", "m", needle="init-model")
    assert navcot(*init, "--out", "base").code == 0
    ft = ("finetune", "--model", "base", "--train", tree.sft, "--max-steps", "1", "--global-batch", "2", "--quiet")
    _refused(navcot, tree.root, *ft, "--out", "m", "--overwrite", needle="init-model")
    assert navcot(*init, "--out", "m", "--overwrite", "--seed", "1").code == 0  # its own stage still may
    assert navcot("data", "synthetic", "--out", "w", *small).code == 0
    _refused(navcot, tree.root, *init, "--out", "w", "--overwrite", needle="data synthetic")


def test_an_output_inside_a_folder_the_command_reads_is_refused(navcot, tree):
    """A rollout's --out inside its --model/--adapter folder changed that folder's hash: it could never resume."""
    pytest.importorskip("torch")
    assert navcot("init-model", "--sft", tree.sft, "--out", "m", "--size", "tiny", "--bench-steps", "0").code == 0
    small = ("--data-dir", "d", "--split", "val_unseen", "--mode", "dap", "--limit", "1", "--quiet")
    _refused(navcot, tree.root, "rollout", *small, "--model", "m", "--out", "m/p.json", needle="inside m")


def test_a_finetune_that_died_saving_is_replaced_with_overwrite(navcot, tree, monkeypatch):
    """A disk that fills while the trained model is saved leaves model/config.json and no run card: the
    folder is navcot's (an unfinished run), and --overwrite replaces it (it was refused as not navcot's)."""
    pytest.importorskip("torch")
    import navcot_cli.training.finetune_card as card_module

    init = ("init-model", "--sft", tree.sft, "--out", "m", "--size", "tiny", "--bench-steps", "0")
    assert navcot(*init).code == 0
    real_save = card_module.save_trained

    def full_disk(model, out, *args, **kwargs):
        (out / "model").mkdir(parents=True, exist_ok=True)
        (out / "model" / "config.json").write_text("{")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(card_module, "save_trained", full_disk)
    ft = ("finetune", "--model", "m", "--train", tree.sft, "--out", "ft", "--max-steps", "1", "--global-batch", "2")
    r = navcot(*ft, "--micro-batch", "2", "--quiet")
    assert r.code != 0 and (tree.root / "ft" / "model" / "config.json").is_file() and "Traceback" not in r.err
    monkeypatch.setattr(card_module, "save_trained", real_save)
    r = navcot(*ft, "--micro-batch", "2", "--quiet", "--overwrite")
    assert r.code == 0, r.err
    assert (tree.root / "ft" / "run_card.json").is_file()


# ---------------------------------------------------------------- locks: two real processes


def _start(args, cwd: Path, env: dict) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "navcot_cli", *map(str, args)],
        cwd=cwd,
        env=env,
        text=True,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def _env(tree) -> dict:
    return {
        **os.environ,
        "PYTHONPATH": SRC + os.pathsep + os.environ.get("PYTHONPATH", ""),
        "NAVCOT_LOCK_DIR": os.environ["NAVCOT_LOCK_DIR"],
        "COLUMNS": "200",
    }


def _wait_locked(path: Path, proc: subprocess.Popen, timeout: float = 60.0) -> None:
    """Until `proc` holds the output lock of `path` (its lock file names the path)."""
    import fcntl

    from navcot_cli.files.locks import lock_dir

    t = time.monotonic()
    while time.monotonic() - t < timeout:
        assert proc.poll() is None, proc.communicate()
        for lp in lock_dir().glob("*.lock"):
            try:
                if os.path.realpath(path) not in lp.read_text():
                    continue
                fd = os.open(lp, os.O_RDONLY)
            except OSError:
                continue
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                fcntl.flock(fd, fcntl.LOCK_UN)
            except OSError:
                return  # held
            finally:
                os.close(fd)
        time.sleep(0.05)
    raise AssertionError(f"{path}: never locked")


def test_a_second_process_on_the_same_whole_file_output_fails_at_once(tree):
    """Two build-sft runs on one --out with other settings: the second used to replace the first."""
    from navcot_cli.datasets import load_episodes

    env = _env(tree)
    out = tree.root / "sft_cot.jsonl"
    # the first reads its labels from standard input: it holds --out until they come
    first = _start(
        [
            "build-sft",
            "--data-dir",
            "d",
            "--split",
            "val_unseen",
            "--tasks",
            "cot",
            "--labels",
            "-",
            "--out",
            out,
            "--json",
        ],
        tree.root,
        env,
    )
    _wait_locked(out, first)
    t = time.monotonic()
    second = subprocess.run(
        [
            sys.executable,
            "-m",
            "navcot_cli",
            "build-sft",
            "--data-dir",
            "d",
            "--split",
            "train",
            "--tasks",
            "dap",
            "--out",
            str(out),
        ],
        cwd=tree.root,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert second.returncode == 1 and time.monotonic() - t < 60
    lines = second.stderr.strip().splitlines()
    assert len(lines) == 1 and "another navcot process is writing it" in lines[0] and str(out) in lines[0], (
        second.stderr
    )
    assert not out.exists() or out.stat().st_size == 0  # the second wrote nothing
    eps = load_episodes(tree.data, "r2r", "val_unseen")
    labels = "".join(
        json.dumps({"instr_id": e.instr_id, "step": s, "label": "stop" if s == len(e.path) - 1 else "door"}) + "\n"
        for e in eps
        for s in range(len(e.path))
    )
    _, se = first.communicate(labels, timeout=120)
    assert first.returncode == 0, se
    assert {json.loads(x)["task"] for x in out.read_text().splitlines()} == {"cot"}  # the first's records
    # the lock went with the first process: a third run takes it
    third = subprocess.run(
        [
            sys.executable,
            "-m",
            "navcot_cli",
            "build-sft",
            "--data-dir",
            "d",
            "--split",
            "train",
            "--tasks",
            "dap",
            "--out",
            str(out),
        ],
        cwd=tree.root,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert third.returncode == 0, third.stderr
    assert {json.loads(x)["task"] for x in out.read_text().splitlines()} == {"dap"}


def test_a_second_process_on_the_same_folder_output_fails_at_once(tree):
    env = _env(tree)
    out = tree.root / "rep"
    args = ["report", tree.preds, "--data-dir", "d", "--out", out, "--quiet"]
    first = _start([*args, "--reasoning", "-"], tree.root, env)  # waits for its reasoning on standard input
    _wait_locked(out, first)
    second = subprocess.run(
        [sys.executable, "-m", "navcot_cli", *map(str, args), "--reasoning", str(tree.steps)],
        cwd=tree.root,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert second.returncode == 1, second.stderr
    lines = second.stderr.strip().splitlines()
    assert len(lines) == 1 and "another navcot process is writing it" in lines[0], second.stderr
    assert not out.exists()
    _, se = first.communicate(tree.steps.read_text(), timeout=120)
    assert first.returncode == 0, se
    assert (out / "report.html").is_file()
