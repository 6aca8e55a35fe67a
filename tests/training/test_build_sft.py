"""build-sft: teacher forcing, tasks, labels, the CLI on the synthetic world; the golden episode
and the other datasets on real data."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from navcot_cli.datasets import load_episodes
from navcot_cli.datasets.sampling import sample_low_resource
from navcot_cli.env.geometry import candidates, start_state
from navcot_cli.env.graph import NavGraphs
from navcot_cli.errors import NavcotError
from navcot_cli.text.captions import CaptionStore
from navcot_cli.text.options import build_options
from navcot_cli.text.parser import parse_cot
from navcot_cli.training.build_sft import BuildSFTConfig, TeacherForcing, build_sft
from navcot_cli.training.sft_samples import step_samples

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
N_PATHS = 4  # val_seen paths kept by the low-resource sampler in most tests (12 instructions)

pytestmark = pytest.mark.synthetic_world


def _episodes(data_dir, n_paths=N_PATHS, seed=0):
    return sample_low_resource(load_episodes(data_dir, "r2r", "val_seen"), n_paths, seed=seed)


def _write_labels(path, episodes, skip=None):
    with open(path, "w") as f:
        for e in episodes:
            for t in range(len(e.path)):
                if (e.instr_id, t) == skip:
                    continue
                label = "stop" if t == len(e.path) - 1 else f"landmark {t}"
                f.write(
                    json.dumps({"instr_id": e.instr_id, "step": t, "label": label, "scores": {}, "view": None}) + "\n"
                )
    return path


def _cfg(tmp_path, data_dir, **kw):
    eps = _episodes(data_dir)
    if "labels" not in kw:
        kw["labels"] = _write_labels(tmp_path / "default_labels.jsonl", eps)
    return BuildSFTConfig(split="val_seen", n_paths=N_PATHS, seed=0, quiet=True, **kw), eps


def _read(path):
    return [json.loads(x) for x in Path(path).read_text().splitlines()]


def test_teacher_forcing_states_and_targets(data_dir, graphs):
    builder = TeacherForcing(graphs, CaptionStore.open("langnav", data_dir=data_dir))
    for ep in _episodes(data_dir):
        g = graphs[ep.scan]
        steps = list(builder.expert_steps(ep))
        assert [s.state.viewpoint for s in steps] == ep.path
        assert steps[0].state == start_state(ep.scan, ep.path[0], ep.heading)
        for t in range(1, len(ep.path)):
            # facing the way it came: the view in which path[t] was seen from path[t-1]
            seen = next(c for c in candidates(g, steps[t - 1].state) if c.viewpoint == ep.path[t])
            assert steps[t].state.view_index == seen.view_index
            assert steps[t - 1].target.viewpoint == ep.path[t]
            assert steps[t].history == f"Step {t}. {steps[t - 1].target.text}"
        assert steps[-1].target.letter == "A" and steps[-1].target.is_stop
        assert steps[0].history == "None"
        # the cached options equal what a rollout builds from the same state (train/test consistency)
        for s in steps:
            assert s.options == build_options(g, s.state, builder.captions)


def test_cot_samples_one_per_step_with_parseable_targets(tmp_path, data_dir):
    cfg, eps = _cfg(tmp_path, data_dir)
    stats = build_sft(data_dir, tmp_path / "sft.jsonl", cfg)
    recs = _read(tmp_path / "sft.jsonl")
    assert stats["episodes"] == len(eps) and stats["samples"] == len(recs) == sum(len(e.path) for e in eps)
    by_id = {r["id"]: r for r in recs}
    assert len(by_id) == len(recs)
    for e in eps:
        last = by_id[f"{e.instr_id}_{len(e.path) - 1}_cot"]
        assert last["completion"] == "Imagination: stop. Filtered observation: A matches the imagination. Action: A."
        first = by_id[f"{e.instr_id}_0_cot"]
        assert f"Input: Instruction: {e.instruction.strip()} Observation: [A. stop, " in first["prompt"]
        assert first["completion"].startswith("Imagination: landmark 0. ")
    for r in recs:
        assert set(r) == {"id", "instr_id", "step", "task", "prompt", "completion", "letters", "action"}
        # the record's letters are the ones the prompt offers, and its action the one the target names
        # (splitting the prompt at ", " would not do: captions hold commas too)
        obs = r["prompt"].rsplit("Observation: [", 1)[1]
        letters = r["letters"]
        assert obs.startswith("A. stop, ") and letters == [chr(65 + i) for i in range(len(letters))]
        assert all(f", {L}. " in obs for L in letters[1:]) and f", {chr(65 + len(letters))}. " not in obs
        parsed = parse_cot(r["completion"], letters)
        assert parsed.status == "ok" and parsed.action == r["action"]
        assert r["prompt"].endswith("\nOutput: ")


def test_pretraining_tasks_and_dap(tmp_path, data_dir):
    cfg, eps = _cfg(tmp_path, data_dir, tasks=("fi", "vif", "ap", "dap", "cot"))
    build_sft(data_dir, tmp_path / "sft.jsonl", cfg)
    recs = {r["id"]: r for r in _read(tmp_path / "sft.jsonl")}
    e = eps[0]
    cot = recs[f"{e.instr_id}_1_cot"]
    fi, vif, ap, dap = (recs[f"{e.instr_id}_1_{t}"] for t in ("fi", "vif", "ap", "dap"))
    # fi + vif + ap pieces concatenate back into the full CoT target, each conditioned on the gold prefix
    assert fi["prompt"] == cot["prompt"] and fi["completion"] == "Imagination: landmark 1."
    assert vif["prompt"] == cot["prompt"] + fi["completion"] + " "
    assert ap["prompt"] == vif["prompt"] + vif["completion"] + " "
    assert ap["prompt"] + ap["completion"] == cot["prompt"] + cot["completion"]
    assert dap["completion"] == ap["completion"] and dap["completion"].startswith("Action: ")
    assert "Output: Action: " in dap["prompt"] and "Imagination" not in dap["prompt"]


def test_dap_needs_no_labels_and_cot_does(tmp_path, data_dir):
    cfg, _ = _cfg(tmp_path, data_dir, tasks=("dap",), labels=None)
    assert build_sft(data_dir, tmp_path / "d.jsonl", cfg)["per_task"]["dap"] > 0
    with pytest.raises(NavcotError, match="needs imagination labels"):  # the config refuses it
        _cfg(tmp_path, data_dir, tasks=("cot",), labels=None)


def test_missing_label_is_a_clear_error_and_writes_nothing(tmp_path, data_dir):
    eps = _episodes(data_dir)
    skip = (eps[1].instr_id, 1)
    labels = _write_labels(tmp_path / "labels.jsonl", eps, skip=skip)
    cfg, _ = _cfg(tmp_path, data_dir, labels=labels)
    out = tmp_path / "sft.jsonl"
    with pytest.raises(NavcotError, match=f"no imagination label for instr_id {skip[0]} step 1"):
        build_sft(data_dir, out, cfg)
    assert not out.exists()


def test_missing_stop_label_defaults_to_stop(tmp_path, data_dir):
    eps = _episodes(data_dir)
    skip = (eps[0].instr_id, len(eps[0].path) - 1)
    cfg, _ = _cfg(tmp_path, data_dir, labels=_write_labels(tmp_path / "l.jsonl", eps, skip=skip))
    build_sft(data_dir, tmp_path / "sft.jsonl", cfg)
    rec = {r["id"]: r for r in _read(tmp_path / "sft.jsonl")}[f"{skip[0]}_{skip[1]}_cot"]
    assert rec["completion"].startswith("Imagination: stop.")


def test_bad_label_line_names_file_line_field(tmp_path, data_dir):
    p = tmp_path / "labels.jsonl"
    p.write_text('{"instr_id": "x", "step": 0, "label": "door"}\n{"instr_id": "x", "step": "one", "label": "hall"}\n')
    cfg, _ = _cfg(tmp_path, data_dir, labels=p)
    with pytest.raises(NavcotError, match=r"labels.jsonl:2: field 'step'"):
        build_sft(data_dir, tmp_path / "o.jsonl", cfg)


def test_missing_caption_is_a_clear_error(tmp_path, data_dir):
    eps = _episodes(data_dir, n_paths=1)
    cfg = BuildSFTConfig(split="val_seen", n_paths=1, tasks=("dap",), quiet=True)
    # canonical captions with every view of the episode's scan but one view of a path viewpoint
    store = CaptionStore.open("langnav", data_dir=data_dir)
    victim = eps[0].path[1]
    caps = tmp_path / "caps.jsonl"
    with open(caps, "w") as f:
        for rec in store.records([eps[0].scan]):
            f.write(json.dumps(rec.to_json()) + "\n")
    full = build_sft(data_dir, tmp_path / "ok.jsonl", BuildSFTConfig(**{**cfg.__dict__, "captions": str(caps)}))
    assert full["samples"] > 0
    lines = [x for x in caps.read_text().splitlines() if json.loads(x)["viewpoint"] != victim]
    caps.write_text("\n".join(lines) + "\n")
    with pytest.raises(NavcotError, match=f"no caption for scan {eps[0].scan} viewpoint {victim} view"):
        build_sft(data_dir, tmp_path / "o.jsonl", BuildSFTConfig(**{**cfg.__dict__, "captions": str(caps)}))


def test_deterministic_and_hf_dataset(tmp_path, data_dir):
    cfg, _ = _cfg(tmp_path, data_dir, tasks=("cot", "dap"))
    build_sft(data_dir, tmp_path / "a.jsonl", cfg)
    build_sft(data_dir, tmp_path / "b.jsonl", cfg, hf_dataset=tmp_path / "hf")
    assert (tmp_path / "a.jsonl").read_bytes() == (tmp_path / "b.jsonl").read_bytes()
    from datasets import load_from_disk

    ds = load_from_disk(str(tmp_path / "hf"))
    assert ds.to_list() == _read(tmp_path / "a.jsonl")


def test_history_full_and_styles(tmp_path, data_dir):
    cfg, eps = _cfg(tmp_path, data_dir, history="full", style="mapgpt")
    build_sft(data_dir, tmp_path / "sft.jsonl", cfg)
    recs = {r["id"]: r for r in _read(tmp_path / "sft.jsonl")}
    e = max(eps, key=lambda x: len(x.path))
    p = recs[f"{e.instr_id}_{len(e.path) - 1}_cot"]["prompt"].rsplit("History: ", 1)[1]
    assert all(f"Step {i}. " in p for i in range(1, len(e.path)))
    assert not any(" go back to <" in r["prompt"].rsplit("Input:", 1)[1] for r in recs.values())


def test_extra_episodes_and_duplicates(tmp_path, data_dir):
    raw = json.loads((data_dir / "R2R" / "R2R_val_seen.json").read_text())
    eps = _episodes(data_dir)
    item = dict(next(x for x in raw if str(x["path_id"]) == str(eps[0].path_id)))
    aug = dict(item, path_id="aug7", instructions=["walk ahead and stop."])
    (tmp_path / "aug.json").write_text(json.dumps([aug]))
    # dap needs no labels, so the whole split plus the extra file goes through
    cfg = BuildSFTConfig(split="val_seen", tasks=("dap",), extra_episodes=tmp_path / "aug.json", quiet=True)
    stats = build_sft(data_dir, tmp_path / "sft.jsonl", cfg)
    ids = {r["instr_id"] for r in _read(tmp_path / "sft.jsonl")}
    assert "aug7_0" in ids and stats["episodes"] == len(load_episodes(data_dir, "r2r", "val_seen")) + 1
    aug_first = next(r for r in _read(tmp_path / "sft.jsonl") if r["id"] == "aug7_0_0_dap")
    assert "Input: Instruction: walk ahead and stop. Observation:" in aug_first["prompt"]
    (tmp_path / "dup.json").write_text(json.dumps([item]))
    with pytest.raises(NavcotError, match="also in r2r val_seen"):
        build_sft(
            data_dir, tmp_path / "o.jsonl", BuildSFTConfig(**{**cfg.__dict__, "extra_episodes": tmp_path / "dup.json"})
        )


def test_low_resource_sampling(tmp_path, data_dir):
    cfg = BuildSFTConfig(split="val_seen", tasks=("dap",), n_paths=3, n_scans=2, seed=1, quiet=True)
    build_sft(data_dir, tmp_path / "a.jsonl", cfg)
    recs = _read(tmp_path / "a.jsonl")
    paths = {r["instr_id"].rsplit("_", 1)[0] for r in recs}
    assert len(paths) == 3
    eps = {e.instr_id: e for e in load_episodes(data_dir, "r2r", "val_seen")}
    assert len({eps[r["instr_id"]].scan for r in recs}) == 2


@pytest.mark.parametrize("dataset", ["r4r", "reverie"])
def test_other_datasets(tmp_path, real_data_dir, dataset):
    cfg = BuildSFTConfig(dataset=dataset, split="val_seen", tasks=("dap",), n_paths=2, quiet=True)
    try:
        stats = build_sft(real_data_dir, tmp_path / "o.jsonl", cfg)
    except NavcotError as e:
        pytest.skip(f"{dataset} not available here: {e}")
    assert stats["samples"] == stats["steps"] > 0


def test_golden_episode(real_data_dir, real_graphs):
    data_dir, graphs = real_data_dir, real_graphs  # the golden episode is a real R2R one
    gold = json.loads((FIXTURES / "golden_r2r_episode.json").read_text())
    md = (FIXTURES / "golden_r2r_episode.md").read_text()
    ep = next(e for e in load_episodes(data_dir, gold["dataset"], gold["split"]) if e.instr_id == gold["instr_id"])
    assert ep.path == gold["path"] and ep.instruction == gold["instruction"]
    builder = TeacherForcing(
        graphs, CaptionStore.open(gold["captions"], data_dir=data_dir), gold["style"], gold["history"]
    )
    steps = list(builder.expert_steps(ep))
    assert len(steps) == len(gold["steps"])
    for st, g in zip(steps, gold["steps"]):
        recs = {r.task: r.to_json() for r in step_samples(ep, st, ("cot", "dap"), g["label"], gold["template"])}
        assert st.state.view_index == g["agent_view"]
        assert [(o.letter, o.viewpoint, o.view_index, o.direction) for o in st.options[1:]] == [
            (c["letter"], c["viewpoint"], c["view"], c["direction"]) for c in g["candidates"]
        ]
        assert st.target.letter == g["target"]
        # each caption is the current viewpoint's view that looks at the candidate
        assert [o.caption for o in st.options[1:]] == [c["caption"] for c in g["candidates"]]
        assert all(
            o.caption == builder.captions.caption(ep.scan, st.state.viewpoint, o.view_index) for o in st.options[1:]
        )
        assert recs["cot"]["prompt"] == g["prompt"] and recs["cot"]["completion"] == g["completion"]
        assert recs["dap"]["prompt"] == g["dap_prompt"] and recs["dap"]["completion"] == g["dap_completion"]
        assert g["prompt"] in md and g["completion"] in md


def test_cli_build_sft_json_and_error(tmp_path, data_dir):
    from navcot_cli.cli import app

    eps = _episodes(data_dir)
    labels = _write_labels(tmp_path / "labels.jsonl", eps)
    args = [
        "build-sft",
        "--split",
        "val_seen",
        "--data-dir",
        str(data_dir),
        "--n-paths",
        str(N_PATHS),
        "--labels",
        str(labels),
        "--tasks",
        "cot,dap",
        "--out",
        str(tmp_path / "o.jsonl"),
    ]
    res = CliRunner().invoke(app, args + ["--json"])
    assert res.exit_code == 0, res.output
    stats = json.loads(res.output)
    assert stats["per_task"] == {"cot": stats["steps"], "dap": stats["steps"]}
    # a bad task name: one line on stderr, a usage error (exit 2), no traceback
    bad = subprocess.run(
        [
            sys.executable,
            "-c",
            "from navcot_cli.cli import main; main()",
            *args[:-2],
            "--tasks",
            "cot,xyz",
            "--out",
            str(tmp_path / "x.jsonl"),
        ],
        capture_output=True,
        text=True,
        env={**os.environ, "NAVCOT_DEBUG": ""},
    )
    assert bad.returncode == 2 and "xyz: not a task" in bad.stderr and "Traceback" not in bad.stderr  # parse time
    assert not (tmp_path / "x.jsonl").exists()


def test_released_start_bug_measures_step0_from_heading_zero(data_dir, graphs):
    from navcot_cli.text.options import direction_phrase

    caps = CaptionStore.open("langnav", data_dir=data_dir)
    fixed, buggy = TeacherForcing(graphs, caps), TeacherForcing(graphs, caps, released_start_bug=True)
    differs = 0
    for ep in _episodes(data_dir, n_paths=10):
        a, b = list(fixed.expert_steps(ep)), list(buggy.expert_steps(ep))
        assert [s.options for s in a[1:]] == [s.options for s in b[1:]]  # only step 0 changes
        for o in b[0].options[1:]:
            assert o.direction == direction_phrase(12, o.view_index)
        differs += a[0].options != b[0].options
    assert differs > 0


def test_label_distribution_reported_and_a_one_label_file_flagged(tmp_path, data_dir):
    """build-sft says how varied the imagination labels of the moves are (the stop step's 'stop' not counted)."""
    cfg, eps = _cfg(tmp_path, data_dir)  # labels "landmark t" at step t
    il = build_sft(data_dir, tmp_path / "sft.jsonl", cfg)["imagination_labels"]
    moves = sum(len(e.path) - 1 for e in eps)
    assert il["steps"] == moves and il["distinct"] == max(len(e.path) - 1 for e in eps)
    assert il["top"][0] == ["landmark 0", len(eps)] and not il["collapsed"]
    one = tmp_path / "one.jsonl"
    one.write_text(
        "".join(
            json.dumps({"instr_id": e.instr_id, "step": t, "label": "stairs", "scores": {}, "view": None}) + "\n"
            for e in eps
            for t in range(len(e.path) - 1)
        )
    )
    cfg, _ = _cfg(tmp_path, data_dir, labels=one)
    il = build_sft(data_dir, tmp_path / "sft1.jsonl", cfg)["imagination_labels"]
    assert il["collapsed"] and il["top"] == [["stairs", moves]] and il["entropy_bits"] == 0.0
    assert "imagination_labels" not in build_sft(
        data_dir, tmp_path / "d.jsonl", _cfg(tmp_path, data_dir, tasks=("dap",), labels=None)[0]
    )


def _word_labels(path, episodes):
    """A label per step that is a word of the instruction (the stop step: "stop"), as label-imagination
    picks a landmark the instruction names."""
    with open(path, "w") as f:
        for e in episodes:
            words = [w.strip(".,").lower() for w in e.instruction.split() if len(w.strip(".,")) > 3]
            for t in range(len(e.path)):
                label = "stop" if t == len(e.path) - 1 else words[t % len(words)]
                f.write(json.dumps({"instr_id": e.instr_id, "step": t, "label": label, "scores": {}, "view": None}))
                f.write("\n")
    return path


def test_verifier_tasks_are_balanced_and_mask_the_label(tmp_path, data_dir):
    eps = _episodes(data_dir)
    labels = _word_labels(tmp_path / "labels.jsonl", eps)
    cfg = BuildSFTConfig(
        split="val_seen", n_paths=N_PATHS, seed=0, quiet=True, labels=labels, tasks=("cot", "tfv", "mev")
    )
    build_sft(data_dir, tmp_path / "sft.jsonl", cfg)
    recs = _read(tmp_path / "sft.jsonl")
    assert len({r["id"] for r in recs}) == len(recs)  # ids unique across the tasks
    cot = {(r["instr_id"], r["step"]): r for r in recs if r["task"] == "cot"}
    tfv = [r for r in recs if r["task"] == "tfv"]
    mev = [r for r in recs if r["task"] == "mev"]
    # TFV: one True (the expert's option) and one False (another option) per step with two or more options
    steps_with_choice = [k for k, r in cot.items() if len(r["letters"]) > 1]
    assert len(tfv) == 2 * len(steps_with_choice) > 0
    assert sum(r["completion"] == "True." for r in tfv) == sum(r["completion"] == "False." for r in tfv)
    for r in tfv:
        cand = r["prompt"].split("Candidate: ")[1][0]
        assert (cand == r["action"]) == (r["completion"] == "True."), r["id"]
        assert r["prompt"].endswith("Answer True or False.\nOutput: ")
    # MEV: the label masked in the instruction, the expert's option as candidate, the label as target
    rows = [json.loads(x) for x in labels.read_text().splitlines()]
    lab = {(x["instr_id"], x["step"]): x["label"] for x in rows}
    want = [k for k in cot if lab[k] != "stop"]
    assert sorted((r["instr_id"], r["step"]) for r in mev) == sorted(want)
    for r in mev:
        label = lab[(r["instr_id"], r["step"])]
        instruction = r["prompt"].split("Instruction: ")[1].split(" Observation:")[0]
        assert "[MASK]" in instruction and r["completion"] == f"{label}."
        assert r["prompt"].split("Candidate: ")[1][0] == r["action"]
    # the same file on a rerun (the False option is seeded by the step's id)
    build_sft(data_dir, tmp_path / "again.jsonl", cfg)
    assert (tmp_path / "again.jsonl").read_bytes() == (tmp_path / "sft.jsonl").read_bytes()


def test_verifier_records_follow_the_templates_field_order(tmp_path, data_dir):
    """With --template navcot-observation-last the tfv/mev queries put History before Observation, as the cot
    records beside them do (and as the rollout's verifier asks them)."""
    eps = _episodes(data_dir)
    labels = _word_labels(tmp_path / "labels.jsonl", eps)
    for template, history_first in (("navcot", False), ("navcot-observation-last", True)):
        cfg = BuildSFTConfig(
            split="val_seen", n_paths=N_PATHS, seed=0, quiet=True, labels=labels, tasks=("cot", "tfv", "mev"),
            template=template,
        )  # fmt: skip
        build_sft(data_dir, tmp_path / f"{template}.jsonl", cfg)
        recs = _read(tmp_path / f"{template}.jsonl")
        assert {r["task"] for r in recs} == {"cot", "tfv", "mev"}
        for r in recs:
            query = r["prompt"][r["prompt"].rindex("Input: Instruction: ") :]
            assert (query.index(" History: ") < query.index(" Observation: [")) == history_first, r["id"]


def test_every_option_filter_records_leave_the_direction_words_nothing_to_say(tmp_path, data_dir):
    """The synthetic world's cause of "learns the format, not the task": the options' direction words alone
    name the expert's letter far above chance (a backbone from scratch learns that and stops), and vif_all,
    the filter step asked of every move option, leaves them at chance, each imagination shown by its option only."""
    from navcot_cli.training.sft_data import load_examples
    from navcot_cli.training.sft_samples import caption_words
    from navcot_cli.training.shortcuts import direction_key, direction_rule_accuracy

    eps = load_episodes(data_dir, "r2r", "train")
    builder = TeacherForcing(NavGraphs.from_data_dir(data_dir), CaptionStore.open("langnav", data_dir=data_dir))
    with open(tmp_path / "labels.jsonl", "w") as f:  # the synthetic world's label: the next place's object
        for e in eps:
            for st in builder.expert_steps(e):
                label = "stop" if st.target.is_stop else caption_words(st.target)[-1]
                f.write(json.dumps({"instr_id": e.instr_id, "step": st.step, "label": label, "scores": {}}) + "\n")
    cfg = BuildSFTConfig(split="train", quiet=True, labels=tmp_path / "labels.jsonl", tasks=("cot", "vif_all"))
    build_sft(data_dir, tmp_path / "sft.jsonl", cfg)
    cot = load_examples(tmp_path / "sft.jsonl", tasks=("cot",))
    every = load_examples(tmp_path / "sft.jsonl", tasks=("vif_all",))

    cot_keys, every_keys = [direction_key(r) for r in cot], [direction_key(r) for r in every]
    rule, chance, moves = direction_rule_accuracy(cot_keys, cot_keys)
    assert moves > 300 and rule > chance + 0.15, (rule, chance)  # the shortcut: 0.78 vs 0.42 here
    rule, chance, _ = direction_rule_accuracy(every_keys, every_keys)
    assert rule <= chance + 0.02, (rule, chance)  # every option a target once: the directions say nothing

    by_step = {}
    for r in every:
        by_step.setdefault((r.instr_id, r.step), []).append(r)
    for c in cot:
        observation = c.prompt.rsplit("Observation: [", 1)[1].split("]")[0]  # the query's, not the example's
        options = dict(re.findall(r"([A-Z])\. ([^,\]]+)", observation))
        moves = list(c.letters[1:])
        got = by_step.get((c.instr_id, c.step), [])
        assert sorted(r.id.rsplit("_", 1)[1] for r in got) == moves, c.id  # one per move option (distinct words here)
        for r in got:
            letter = r.id.rsplit("_", 1)[1]
            word = r.prompt.rsplit("Imagination: ", 1)[1].rstrip(". ")
            assert r.completion == f"Filtered observation: {letter} matches the imagination."
            assert [L for L in moves if re.search(rf"\b{word}\b", options[L])] == [letter], (r.id, word)
            assert r.prompt.startswith(c.prompt) and r.action == c.action
