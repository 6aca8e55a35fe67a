"""The resumable writer keeps every valid record, locks its file, and leaves no temp files behind."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from navcot_cli.errors import NavcotError
from navcot_cli.files.atomic import TMP_SUFFIX, atomic_open, clean_stale_tmp, write_json
from navcot_cli.files.fingerprint import card_path
from navcot_cli.files.resumable import ResumableWriter

SRC = str(Path(__file__).resolve().parents[1] / "src")


def _recs(n, start=0):
    return [{"id": i, "text": f"record {i}"} for i in range(start, start + n)]


def _fill(path: Path, recs) -> bytes:
    data = "".join(json.dumps(r) + "\n" for r in recs).encode()
    path.write_bytes(data)
    return data


def _run_writer(path, todo):
    with ResumableWriter(path, key_fn=lambda r: r["id"]) as w:
        for r in todo:
            if r["id"] not in w.done:
                w.write(r)
        return w


def test_corrupt_middle_line_is_an_error_naming_file_line_and_the_file_stays_byte_identical(tmp_path):
    path = tmp_path / "out.jsonl"
    good = _fill(path, _recs(5))
    lines = good.split(b"\n")
    lines[2] = b'{"id": 2, "text": "rec'  # a line broken in the middle of the file, 3 good lines after it
    bad = b"\n".join(lines)
    path.write_bytes(bad)
    before = os.stat(path)
    with pytest.raises(NavcotError, match=rf"^{path}:3: not valid JSON"):
        ResumableWriter(path, key_fn=lambda r: r["id"])
    assert path.read_bytes() == bad  # nothing cut, nothing appended
    assert os.stat(path).st_mtime_ns == before.st_mtime_ns
    # a middle line that is JSON but not an object, or not this stage's record: the same
    for mid, msg in ((b"[1, 2]", "expected a JSON object"), (b'{"other": 1}', "not a record of this stage")):
        lines[2] = mid
        path.write_bytes(b"\n".join(lines))
        with pytest.raises(NavcotError, match=rf"^{path}:3: {msg}"):
            ResumableWriter(path, key_fn=lambda r: r["id"])
        assert path.read_bytes() == b"\n".join(lines)


def test_torn_last_line_is_dropped_and_redone(tmp_path):
    full = tmp_path / "full.jsonl"
    _run_writer(full, _recs(6))
    text = full.read_bytes()
    cut = text.index(b"\n", text.index(b'"id": 3')) - 5
    # a kill in the middle of record 3's write; and one right after the final "}" (newline lost)
    for tail in (text[:cut], text[: cut + 5]):
        part = tmp_path / "part.jsonl"
        part.write_bytes(tail)
        w = _run_writer(part, _recs(6))
        assert part.read_bytes() == text
        assert w.resumed == (3 if tail == text[:cut] else 4)
        assert w.dropped_torn == (tail == text[:cut])
    # a complete last line (its newline written) is never torn: one that is not JSON is refused, kept as it is
    for mine in (text[:cut] + b"\n", b"my notes\n"):  # (issue: a one-line file of notes was replaced, exit 0)
        part.write_bytes(mine)
        with pytest.raises(NavcotError, match=rf"^{part}:\d+: not valid JSON"):
            ResumableWriter(part, key_fn=lambda r: r["id"])
        assert part.read_bytes() == mine
    # blank lines are kept and skipped; a rerun with all done writes nothing
    part.write_bytes(text + b"\n")
    assert _run_writer(part, _recs(6)).written == 0 and part.read_bytes() == text + b"\n"


_HOLD = """
import sys, time
sys.path.insert(0, {src!r})
from navcot_cli.files.resumable import ResumableWriter
with ResumableWriter(sys.argv[1], key_fn=lambda r: r["id"]) as w:
    w.write({{"id": "first"}})
    print("locked", flush=True)
    time.sleep(60)
"""


def test_a_second_process_on_the_same_file_fails_at_once(tmp_path):
    from navcot_cli.datasets.synthetic import make_synthetic_world

    world = tmp_path / "world"
    make_synthetic_world(world, scans=3, train_paths=2, val_paths=2)
    out = tmp_path / "out.jsonl"
    holder = subprocess.Popen(
        [sys.executable, "-c", _HOLD.format(src=SRC), str(out)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        before = out.read_bytes()
        t0 = time.monotonic()
        second = subprocess.run(
            [
                sys.executable,
                "-m",
                "navcot_cli",
                "extract-landmarks",
                "--out",
                str(out),
                "--data-dir",
                str(world),
                "--split",
                "val_unseen",
            ],
            capture_output=True,
            text=True,
            env={**os.environ, "PYTHONPATH": SRC},
            timeout=120,
        )
        assert time.monotonic() - t0 < 60  # it does not wait for the lock
        assert second.returncode == 1
        assert second.stderr.strip().splitlines() == [
            f"Error: {out}: another navcot process is writing this file (it is locked); "
            "wait for it to finish or choose another --out"
        ]
        assert out.read_bytes() == before
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    # the lock dies with its process: a new writer resumes after the kill
    w = _run_writer(out, [{"id": "first"}, {"id": "second"}])
    assert w.resumed == 1 and out.read_text().splitlines() == ['{"id": "first"}', '{"id": "second"}']


def test_nothing_is_left_when_a_new_file_gets_no_record(tmp_path):
    out = tmp_path / "new.jsonl"
    with pytest.raises(RuntimeError), ResumableWriter(out, key_fn=lambda r: r["id"], settings={"stage": "x"}):
        raise RuntimeError("the model failed to load")
    assert not out.exists() and not card_path(out).exists()
    with pytest.raises(NavcotError, match="is a folder"):
        ResumableWriter(tmp_path, key_fn=lambda r: r["id"])
    (tmp_path / "file").write_text("x")
    with pytest.raises(NavcotError, match="cannot write here"):
        ResumableWriter(tmp_path / "file" / "out.jsonl", key_fn=lambda r: r["id"])


def test_settings_in_the_run_card_and_a_refusal_naming_the_first_difference(tmp_path):
    out = tmp_path / "o.jsonl"
    s1 = {"stage": "t", "model": "sha256:aaa", "dtype": "float32", "max_new_tokens": 64}
    with ResumableWriter(out, key_fn=lambda r: r["id"], settings=s1) as w:
        w.write({"id": 1})
    card = json.loads(card_path(out).read_text())
    assert card["settings"] == s1 and card["fingerprint"]
    before = out.read_bytes()
    for k, v in (("dtype", "bfloat16"), ("max_new_tokens", 8), ("model", "sha256:bbb")):
        with pytest.raises(NavcotError, match=rf"fingerprint.*: {k} is .* now, was "):
            ResumableWriter(out, key_fn=lambda r: r["id"], settings={**s1, k: v})
        assert out.read_bytes() == before
    with pytest.raises(NavcotError, match="lookahead is 8 now and was not recorded"):
        ResumableWriter(out, key_fn=lambda r: r["id"], settings={**s1, "lookahead": 8})
    with ResumableWriter(out, key_fn=lambda r: r["id"], settings=s1) as w:  # same settings: resumes
        assert w.done == {1}
    with ResumableWriter(out, key_fn=lambda r: r["id"], settings={**s1, "dtype": "bfloat16"}, overwrite=True) as w:
        assert w.done == set()
    assert out.read_bytes() == b"" and json.loads(card_path(out).read_text())["settings"]["dtype"] == "bfloat16"
    # records without a card: their settings are unknown, so no resume
    card_path(out).unlink()
    out.write_text('{"id": 1}\n')
    with pytest.raises(NavcotError, match="no run card"):
        ResumableWriter(out, key_fn=lambda r: r["id"], settings=s1)


_KILLED_ATOMIC = """
import sys, time
sys.path.insert(0, {src!r})
from navcot_cli.files.atomic import atomic_open
with atomic_open(sys.argv[1]) as f:
    f.write("partial")
    f.flush()
    print("writing", flush=True)
    time.sleep(60)
"""


def test_a_killed_atomic_write_leaves_a_temp_file_the_next_write_removes(tmp_path):
    out = tmp_path / "preds.json"
    p = subprocess.Popen(
        [sys.executable, "-c", _KILLED_ATOMIC.format(src=SRC), str(out)], stdout=subprocess.PIPE, text=True
    )
    assert p.stdout.readline().strip() == "writing"
    tmps = list(tmp_path.glob(f"preds.json.*{TMP_SUFFIX}"))
    assert len(tmps) == 1 and not out.exists()
    assert clean_stale_tmp(out) == 0  # a live writer's temp file is kept
    p.send_signal(signal.SIGKILL)
    p.wait()
    assert tmps[0].exists()
    write_json(out, [1, 2])
    assert sorted(x.name for x in tmp_path.iterdir()) == ["preds.json"]
    assert json.loads(out.read_text()) == [1, 2]
    with pytest.raises(ZeroDivisionError):  # a failed write removes its own temp file at once
        with atomic_open(out) as f:
            f.write("x")
            raise ZeroDivisionError
    assert sorted(x.name for x in tmp_path.iterdir()) == ["preds.json"]


_KILLED_DIR = """
import sys, time
sys.path.insert(0, {src!r})
from navcot_cli.files.atomic import atomic_dir
with atomic_dir(sys.argv[1]) as d:
    (d / "part-0.arrow").write_text("half a dataset")
    print("writing", flush=True)
    time.sleep(60)
"""


def test_a_killed_folder_build_is_removed_by_the_next_one(tmp_path):
    """build-sft --hf-dataset's folder: built beside the target and swapped in; a kill leaves a temp folder."""
    from navcot_cli.files.atomic import atomic_dir

    out = tmp_path / "sft_ds"
    p = subprocess.Popen(
        [sys.executable, "-c", _KILLED_DIR.format(src=SRC), str(out)], stdout=subprocess.PIPE, text=True
    )
    assert p.stdout.readline().strip() == "writing"
    assert clean_stale_tmp(out) == 0  # still being built
    p.send_signal(signal.SIGKILL)
    p.wait()
    assert len(list(tmp_path.glob(f"sft_ds.*{TMP_SUFFIX}"))) == 1 and not out.exists()
    with atomic_dir(out) as d:
        (d / "state.json").write_text("{}")
    assert sorted(x.name for x in tmp_path.iterdir()) == ["sft_ds"]
    assert sorted(x.name for x in out.iterdir()) == [".navcot", "state.json"]  # its marker: navcot made it


def test_stages_never_delete_good_records(navcot, tmp_path, monkeypatch):
    """The losses the old writer caused: landmark records and paid model answers after a bad middle line."""
    import navcot_cli.models as models
    from navcot_cli.datasets.synthetic import make_synthetic_world
    from navcot_cli.labelling.landmarks import LandmarkConfig, extract_landmarks
    from navcot_cli.models.backends.fake import FakeBackend
    from navcot_cli.models.spec import BackendSpec

    world = tmp_path / "world"
    make_synthetic_world(world, scans=3, train_paths=2, val_paths=4)
    out = tmp_path / "lm.jsonl"
    args = ["extract-landmarks", "--data-dir", world, "--split", "val_unseen", "--out", out, "--quiet", "--json"]
    assert navcot(*args).code == 0
    lines = out.read_bytes().split(b"\n")
    assert len(lines) > 6
    lines[1] = lines[1][:-3] + b"\x00\x00\x00"  # a damaged record with 10 good ones after it
    out.write_bytes(b"\n".join(lines))
    r = navcot(*args)
    assert r.code == 1 and len(r.err.strip().splitlines()) == 1 and "Traceback" not in r.err
    assert r.err.startswith(f"Error: {out}:2: not valid JSON")
    assert out.read_bytes() == b"\n".join(lines)

    # the answer cache: every paid answer is kept
    (tmp_path / "m").mkdir()
    monkeypatch.setattr(models, "get_backend", lambda *a, **k: FakeBackend(responses={"Instruction": "door"}))
    cfg = LandmarkConfig(split="val_unseen", backend=BackendSpec("hf", model=str(tmp_path / "m")), quiet=True)
    cache = tmp_path / "answers.jsonl"
    extract_landmarks(world, tmp_path / "a.jsonl", cfg, cache_path=cache)
    answers = cache.read_bytes().split(b"\n")
    answers[2] = b"{not json"
    cache.write_bytes(b"\n".join(answers))
    with pytest.raises(NavcotError, match=rf"^{cache}:3: not valid JSON"):
        extract_landmarks(world, tmp_path / "b.jsonl", cfg, cache_path=cache)
    assert cache.read_bytes() == b"\n".join(answers) and not (tmp_path / "b.jsonl").exists()
