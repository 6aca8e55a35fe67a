"""`--config FILE`: a stage's options from TOML, YAML, JSON or a run card, the command line overriding them; a
bad key or value is one line naming the file and the key; a run card's `options` replay the run byte for byte."""

from __future__ import annotations

import json

import pytest
import typer.main

from navcot_cli.cli import app, load_commands

pytestmark = pytest.mark.synthetic_world


def _leaves(group, prefix=()):
    for name in group.list_commands(None):
        cmd = group.get_command(None, name)  # as the command line looks it up
        if hasattr(cmd, "commands"):
            yield from _leaves(cmd, prefix + (name,))
        else:
            yield prefix + (name,), cmd


def test_every_stage_command_takes_a_config_file():
    load_commands()
    root = typer.main.get_command(app)
    for path, cmd in _leaves(root):
        has = any(p.name == "config" for p in cmd.params)
        assert has == (path != ("schema",)), f"navcot {' '.join(path)}: --config {'missing' if not has else ''}"


@pytest.mark.parametrize(
    "name, text",
    [
        ("score.toml", 'data_dir = "{w}"\nsplit = "val_unseen"\njson = true\n'),
        ("score.yaml", "data-dir: {w}\nsplit: val_unseen\njson: true\n"),
        ("score.json", '{{"data_dir": "{w}", "split": "val_unseen", "json": true}}'),
    ],
)
def test_a_config_file_gives_what_the_command_line_gives(navcot, data_dir, tmp_path, name, text):
    preds = tmp_path / "oracle.json"
    assert navcot("data", "oracle", "--data-dir", data_dir, "--split", "val_unseen", "--out", preds).code == 0
    cfg = tmp_path / name
    cfg.write_text(text.format(w=data_dir))
    by_flags = navcot("score", preds, "--data-dir", data_dir, "--split", "val_unseen", "--json")
    by_file = navcot("score", preds, "--config", cfg)
    assert by_file.code == 0 and json.loads(by_file.out) == json.loads(by_flags.out)


def test_the_command_line_overrides_the_file(navcot, data_dir, tmp_path):
    preds = tmp_path / "walk.json"
    cfg = tmp_path / "walk.toml"
    cfg.write_text(f'data_dir = "{data_dir}"\nsplit = "val_unseen"\nsteps = 2\nout = "{preds}"\n')
    assert navcot("data", "random-walk", "--config", cfg, "--steps", "3").code == 0
    lengths = {len(p["trajectory"]) for p in json.loads(preds.read_text())}
    assert lengths <= {1, 2, 3, 4} and max(lengths) == 4  # 3 moves from the start, not 2


@pytest.mark.parametrize(
    "text, needle",
    [
        (
            'max_step = 4\nmodel = "m"\n',
            "cfg.toml: key 'max_step' is not an option of navcot finetune; did you mean 'max_steps'?",
        ),
        ('max_steps = "four"\n', "cfg.toml: key 'max_steps':"),
        ("lr = -1.0\n", "cfg.toml: key 'lr': -1.0 is not a finite number > 0"),
        ('method = "bais"\n', "cfg.toml: key 'method': 'bais' is not one of"),
        ("max_steps = 4\n[nested]\n", "cfg.toml: key 'nested' is not an option"),
        ("max_steps = = 4\n", "cfg.toml: not TOML"),
        ('tasks = ["cot", "dap"]\n', "cfg.toml: key 'tasks': expected one value, got a list"),
        ("seed = true\n", "cfg.toml: key 'seed': expected a value, got true"),
        ("max-steps = 4\nmax_steps = 5\n", "cfg.toml: key 'max_steps' gives --max-steps a second time"),
    ],
)
def test_a_bad_config_is_one_line_naming_the_file_and_key(navcot, tmp_path, text, needle):
    cfg = tmp_path / "cfg.toml"
    cfg.write_text(text)
    out = tmp_path / "run"
    r = navcot("finetune", "--config", cfg, "--model", tmp_path, "--train", cfg, "--out", out)
    lines = r.err.strip().splitlines()
    assert r.code != 0 and len(lines) == 1 and "Traceback" not in r.err, r.err
    assert needle in lines[0], lines[0]
    assert not out.exists()


def test_a_config_of_another_kind_is_refused(navcot, tmp_path):
    cfg = tmp_path / "cfg.ini"
    cfg.write_text("[x]\n")
    r = navcot("score", tmp_path / "p.json", "--config", cfg)
    assert r.code != 0 and "expected a .toml, .yaml, .yml, .json file" in r.err


def test_run_cards_replay_a_rollout_and_a_finetune_byte_for_byte(navcot, data_dir, tmp_path, monkeypatch):
    """The options a run was given are in its run card; `--config CARD` with another --out writes the same bytes."""
    from navcot_cli.models.weights.tiny import make_tiny_llama

    monkeypatch.chdir(tmp_path)
    sft = tmp_path / "sft.jsonl"
    assert (
        navcot("build-sft", "--data-dir", data_dir, "--split", "val_unseen", "--tasks", "dap", "--out", sft).code == 0
    )
    make_tiny_llama(tmp_path / "model", [json.loads(line)["prompt"] for line in sft.read_text().splitlines()])
    run = ["finetune", "--model", "model", "--train", "sft.jsonl", "--max-steps", "3", "--global-batch", "2", "--quiet"]
    assert navcot(*run, "--out", "run1", "--lr", "0.01").code == 0
    card = json.loads((tmp_path / "run1" / "run_card.json").read_text())
    assert card["options"]["lr"] == 0.01 and card["options"]["max_steps"] == 3 and "seed" not in card["options"]
    assert navcot("finetune", "--config", "run1/run_card.json", "--out", "run2").code == 0
    weights = "adapter/bias_tuning.safetensors"
    assert (tmp_path / "run1" / weights).read_bytes() == (tmp_path / "run2" / weights).read_bytes()

    roll = ["rollout", "--data-dir", data_dir, "--split", "val_unseen", "--mode", "dap", "--model", "model"]
    assert navcot(*roll, "--adapter", "run1", "--limit", "4", "--out", "p1.json", "--reasoning", "r1.jsonl").code == 0
    replay = navcot(
        "rollout", "--config", "p1.json.episodes.jsonl.run.json", "--out", "p2.json", "--reasoning", "r2.jsonl"
    )
    assert replay.code == 0, replay.err
    assert (tmp_path / "p1.json").read_bytes() == (tmp_path / "p2.json").read_bytes()
    assert (tmp_path / "r1.jsonl").read_bytes() == (tmp_path / "r2.jsonl").read_bytes()


def test_a_run_card_without_options_says_so(navcot, tmp_path):
    card = tmp_path / "old.json.episodes.jsonl.run.json"  # what a rollout of the previous version left
    card.write_text(json.dumps({"navcot": "0.1.0", "fingerprint": "x", "settings": {"stage": "rollout"}}))
    r = navcot("rollout", "--config", card, "--out", tmp_path / "p.json")
    assert r.code != 0 and "a run card without the options its run was given" in r.err


def test_a_lone_value_for_a_repeated_option_is_a_list_of_one(navcot, data_dir, tmp_path):
    cfg = tmp_path / "check.toml"
    cfg.write_text(f'data_dir = "{data_dir}"\nsplit = "val_unseen"\n')  # data check --split repeats
    assert navcot("data", "check", "--config", cfg).code == 0
