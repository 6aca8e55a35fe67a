"""One CLI dialect: the same option names, choices checked at parse time, commands in pipeline order."""

from __future__ import annotations

import json

import pytest
import typer.main

from navcot_cli.cli import PIPELINE, app, load_commands, options_models
from navcot_cli.cli import options as o


def _leaves(group, prefix=()):
    for name, cmd in group.commands.items():
        if hasattr(cmd, "commands"):
            yield from _leaves(cmd, prefix + (name,))
        else:
            yield " ".join(prefix + (name,)), cmd


load_commands()  # typer builds the group from the commands registered so far
ROOT = typer.main.get_command(app)
COMMANDS = dict(_leaves(ROOT))


def _opts(cmd) -> dict[str, object]:
    return {flag: p for p in cmd.params for flag in (*p.opts, *p.secondary_opts)}


def _choices(param) -> set[str]:
    """The values of the Enum an option is declared with."""
    return {m.value for m in param.get_runtime_param().annotation}


def test_every_enum_matches_the_list_its_stage_uses():
    from navcot_cli.datasets import LOADERS
    from navcot_cli.evaluation.metrics import SPL_CONVENTIONS
    from navcot_cli.labelling.caption import LAYOUTS
    from navcot_cli.models.weights.peft_methods import METHODS
    from navcot_cli.models.weights.tiny import SIZES
    from navcot_cli.navigation.rollout import MODES
    from navcot_cli.records.formats import SFT_TASKS
    from navcot_cli.text.captions import FORMATS
    from navcot_cli.text.options import STYLES
    from navcot_cli.text.prompts import TEMPLATES

    values = lambda e: sorted(m.value for m in e)  # noqa: E731
    assert values(o.DatasetName) == sorted(LOADERS)
    assert values(o.SplConvention) == sorted(SPL_CONVENTIONS)
    assert values(o.ImageLayout) == sorted(LAYOUTS)
    assert values(o.Method) == sorted(METHODS)
    assert values(o.ModelSize) == sorted(SIZES)
    assert values(o.Mode) == sorted(MODES)
    assert values(o.CaptionFormat) == sorted(FORMATS)
    assert values(o.Style) == sorted(STYLES)
    assert values(o.TemplateName) == sorted(TEMPLATES)
    assert sorted(o.SFT_TASKS) == sorted(SFT_TASKS)


def test_server_choices_are_the_flavour_registry():
    """--server offers auto and every entry of models.flavours, and its help names them: one entry adds a server."""
    from navcot_cli.models.backends.flavours import FLAVOURS

    assert [m.value for m in options_models.ServerFlavour] == ["auto", *FLAVOURS]
    for name in ("rollout", "extract-landmarks"):
        server = _opts(COMMANDS[name])["--server"]
        assert _choices(server) == {"auto", *FLAVOURS}, name
        assert all(f in server.help for f in FLAVOURS), server.help


def test_help_lists_commands_in_pipeline_order():
    names = ROOT.list_commands(None)
    known = [n for n in names if n in PIPELINE]
    assert known == [n for n in PIPELINE if n in names]
    assert names[0] == "data"
    assert names.index("build-sft") < names.index("finetune") < names.index("rollout") < names.index("score")


def test_one_dialect_for_backends_models_and_outputs():
    writers = {
        "caption",
        "extract-landmarks",
        "label-imagination",
        "label",
        "build-sft",
        "init-model",
        "finetune",
        "rollout",
        "merge-rollouts",
        "report",
        "data synthetic",
        "data make-r4r",
        "data import-captions",
        "data oracle",
        "data random-walk",
    }
    for name in writers:
        opts = _opts(COMMANDS[name])
        assert "--out" in opts and "-o" in opts, f"navcot {name} has no --out/-o"
    for name, cmd in COMMANDS.items():
        opts = _opts(cmd)
        assert "--model-name" not in opts, name
        if "--backend" in opts:
            assert _choices(opts["--backend"]) <= {"hf", "openai", "offline"}, name
    assert _choices(_opts(COMMANDS["rollout"])["--backend"]) == {"hf", "openai"}
    assert _choices(_opts(COMMANDS["extract-landmarks"])["--backend"]) == {"offline", "hf", "openai"}
    for name in ("rollout", "extract-landmarks"):
        assert "--served-model" in _opts(COMMANDS[name]), name
    # --max-steps means optimizer steps only; a rollout caps moves
    assert "--max-steps" in _opts(COMMANDS["finetune"]) and "--max-steps" not in _opts(COMMANDS["rollout"])
    assert "--max-moves" in _opts(COMMANDS["rollout"])
    # score and report take the predictions the same way: the first argument
    for name in ("score", "report"):
        first = COMMANDS[name].params[0]
        assert first.name == "predictions" and first.param_type_name == "argument", name


def test_prompt_flags_exist_on_build_sft_and_rollout():
    for flag in ("--template", "--style", "--history", "--released-start-bug"):
        for name in ("build-sft", "rollout"):
            assert flag in _opts(COMMANDS[name]), f"navcot {name} lacks {flag}"


@pytest.mark.parametrize(
    "args, needle",
    [
        (("finetune", "--model", "m", "--train", "t", "--out", "o", "--method", "bais"), "'bais' is not one of 'bias'"),
        (("finetune", "--model", "m", "--train", "t", "--out", "o", "--precision", "bf17"), "'bf17' is not one of"),
        (("rollout", "--split", "s", "--out", "o", "--dtype", "float8"), "'float8' is not one of"),
        (("rollout", "--split", "s", "--out", "o", "--device", "gpu"), "'gpu' is not a torch device"),
        (("rollout", "--split", "s", "--out", "o", "--mode", "cot"), "'cot' is not one of"),
        (
            ("rollout", "--split", "s", "--out", "o", "--backend", "transformers"),
            "'transformers' is not one of 'hf', 'openai'",
        ),
        (("rollout", "--split", "s", "--out", "o", "--template", "nav"), "'nav' is not one of"),
        (("build-sft", "--out", "o", "--style", "fancy"), "'fancy' is not one of"),
        (("build-sft", "--out", "o", "--history", "some"), "'some' is not one of 'last', 'full'"),
        (("build-sft", "--out", "o", "--dataset", "r3r"), "'r3r' is not one of"),
        (("build-sft", "--out", "o", "--tasks", "cot,fly"), "fly: not a task"),
        (("score", "p.json", "--split", "s", "--spl-convention", "odd"), "'odd' is not one of 'hamt', 'anderson'"),
        (("extract-landmarks", "--out", "o", "--backend", "gpt"), "'gpt' is not one of 'offline', 'hf', 'openai'"),
        (("finetune", "--model", "m", "--train", "t", "--out", "o", "--lr", "nan"), "nan is not a finite number > 0"),
        (("finetune", "--model", "m", "--train", "t", "--out", "o", "--lr", "0"), "0.0 is not a finite number > 0"),
        (("finetune", "--model", "m", "--train", "t", "--out", "o", "--max-steps", "0"), "'--max-steps'"),
        (("finetune", "--model", "m", "--train", "t", "--out", "o", "--micro-batch", "0"), "'--micro-batch'"),
        (("rollout", "--split", "s", "--out", "o", "--limit", "-3"), "'--limit'"),
        (("rollout", "--split", "s", "--out", "o", "--max-steps", "3"), "No such option: --max-steps"),
        # a seed beyond 64 bits was a traceback deep in torch / numpy (issue: reliability sweep)
        (("rollout", "--split", "s", "--out", "o", "--seed", "99999999999999999999999"), "'--seed'"),
        (("finetune", "--model", "m", "--train", "t", "--out", "o", "--seed", "-1"), "'--seed'"),
        (("init-model", "--sft", "t", "--out", "o", "--seed", str(2**64)), "'--seed'"),
        # counts beyond any run: a global batch of 10^23 loaded the model and hung, --bench-steps ran forever
        (("finetune", "--model", "m", "--train", "t", "--out", "o", "--global-batch", str(10**23)), "'--global-batch'"),
        (("init-model", "--sft", "t", "--out", "o", "--bench-steps", str(10**23)), "'--bench-steps'"),
        (("rollout", "--split", "s", "--out", "o", "--max-moves", str(10**23)), "'--max-moves'"),
        (("rollout", "--split", "s", "--out", "o", "--samples", "1000000"), "'--samples'"),
        # the report stage's own range (30-600), not a wider one that passes parsing and fails later
        (("report", "p.json", "--reasoning", "r.jsonl", "--out", "o", "--dpi", "20"), "'--dpi'"),
        (("report", "p.json", "--reasoning", "r.jsonl", "--out", "o", "--dpi", "700"), "'--dpi'"),
    ],
)
def test_choices_and_ranges_fail_at_parse_time(navcot, tmp_path, monkeypatch, args, needle):
    monkeypatch.chdir(tmp_path)
    r = navcot(*args)
    lines = r.err.strip().splitlines()
    assert r.code == 2 and len(lines) == 1 and lines[0].startswith("Error: ") and needle in lines[0], r.err
    assert list(tmp_path.iterdir()) == []  # nothing created


def test_every_integer_option_has_a_range():
    """No integer option takes any number Python can parse: each has a floor and a ceiling (beyond 64 bits
    was a traceback deep in torch or numpy; 10^6 samples grew memory without a word)."""
    import click
    import typer

    from navcot_cli.cli import app

    unbounded = []

    def walk(command, path):
        if isinstance(command, click.Group):
            for name, sub in command.commands.items():
                walk(sub, [*path, name])
            return
        for p in command.params:
            if isinstance(p.type, click.IntRange):
                if p.type.min is None or p.type.max is None:
                    unbounded.append(f"{' '.join(path)} {p.opts[0]}")
            elif p.type is click.INT:
                unbounded.append(f"{' '.join(path)} {p.opts[0]}")

    walk(typer.main.get_command(app), [])
    assert unbounded == []


def test_rollout_refuses_a_model_trained_on_other_prompts(tmp_path):
    from navcot_cli.errors import NavcotError
    from navcot_cli.navigation.rollout import RolloutConfig, check_prompts_match_training

    run = tmp_path / "run"
    (run / "adapter").mkdir(parents=True)
    prompt = {"template": "navcot", "style": "mapgpt", "history": "last", "released_start_bug": False, "tasks": ["cot"]}
    (run / "run_card.json").write_text(json.dumps({"prompt": prompt}))
    check_prompts_match_training(RolloutConfig(style="mapgpt"), adapter=run)
    check_prompts_match_training(RolloutConfig(style="mapgpt"), adapter=run / "adapter")
    with pytest.raises(NavcotError, match="--style mapgpt in training, navcot here"):
        check_prompts_match_training(RolloutConfig(), adapter=run / "adapter")
    with pytest.raises(NavcotError, match="--released-start-bug off in training, on here"):
        check_prompts_match_training(RolloutConfig(style="mapgpt", released_start_bug=True), adapter=run)
    with pytest.raises(NavcotError, match="--template navcot in training, navcot-released here"):
        check_prompts_match_training(RolloutConfig(style="mapgpt", template="navcot-released"), adapter=run)
    # a dap model reads the dap template whatever --template build-sft had
    (run / "run_card.json").write_text(json.dumps({"prompt": {**prompt, "tasks": ["dap"]}}))
    check_prompts_match_training(RolloutConfig(style="mapgpt", mode="dap"), adapter=run)
    # a run card without prompt settings (an older run) is not checked
    (run / "run_card.json").write_text(json.dumps({"config": {}}))
    check_prompts_match_training(RolloutConfig(), adapter=run)


def test_build_sft_records_prompt_settings_and_finetune_carries_them(tmp_path):
    from navcot_cli.datasets.synthetic import make_synthetic_world
    from navcot_cli.training.build_sft import BuildSFTConfig, build_sft, sft_card_path
    from navcot_cli.training.finetune import FinetuneConfig
    from navcot_cli.training.finetune_card import _trained_prompt_settings

    world = tmp_path / "w"
    make_synthetic_world(world, scans=3, train_paths=3, val_paths=2)
    out = tmp_path / "sft.jsonl"
    cfg = BuildSFTConfig(split="train", tasks=("dap",), style="mapgpt", history="full", quiet=True)
    build_sft(world, out, cfg)
    card = json.loads(sft_card_path(out).read_text())
    assert card["prompt"] == {
        "template": "navcot",
        "style": "mapgpt",
        "history": "full",
        "released_start_bug": False,
        "tasks": ["dap"],
    }
    assert card["samples"] == sum(1 for _ in out.open())
    ft = FinetuneConfig(model="m", out=str(tmp_path / "run"), train=str(out))
    assert _trained_prompt_settings(ft) == card["prompt"]


def test_partner_flags_say_what_they_need(navcot, tmp_path):
    from navcot_cli.datasets.synthetic import make_synthetic_world

    world = tmp_path / "w"
    make_synthetic_world(world, scans=3, train_paths=3, val_paths=2)
    out = tmp_path / "out"
    out.mkdir()
    cases = [
        (("build-sft", "--tasks", "dap", "--n-scans", "2"), "--n-scans needs --n-paths"),
        (("extract-landmarks", "--backend", "hf"), "--backend hf needs --model"),
        (("extract-landmarks", "--model", "org/name"), "--model needs --backend hf"),
        (("extract-landmarks", "--served-model", "gpt"), "--served-model needs --backend openai"),
        (("extract-landmarks", "--base-url", "http://x"), "--base-url needs --backend openai"),
        (("rollout", "--split", "val_unseen"), "--backend hf needs --model"),
        (("rollout", "--split", "val_unseen", "--backend", "openai"), "--backend openai needs --base-url"),
        (
            ("rollout", "--split", "val_unseen", "--backend", "openai", "--base-url", "http://x", "--model", "org/m"),
            "--model needs --backend hf",
        ),
        (
            ("rollout", "--split", "val_unseen", "--model", "org/m", "--sim-model", "org/minilm"),
            "--sim-model needs --mode llm-clip",
        ),
    ]
    for args, needle in cases:
        r = navcot(*args, "--data-dir", world, "--out", out / "x.json")
        lines = r.err.strip().splitlines()
        assert r.code == 1 and len(lines) == 1 and needle in lines[0], (args, r.err)
    assert list(out.iterdir()) == []


@pytest.mark.slow
def test_reverie_version_reaches_every_data_stage(navcot, tmp_path, real_data_dir):
    """--version v1 on extract-landmarks, label-imagination, build-sft and data random-walk reads REVERIE v1
    (val_seen: 1,423 instructions; v2, the default: 1,384), as score and rollout do."""
    d = ("--dataset", "reverie", "--split", "val_seen", "--data-dir", real_data_dir)
    for v, n in (("v1", 1423), (None, 1384)):
        ver = ("--version", v) if v else ()
        r = navcot("extract-landmarks", *d, *ver, "--out", tmp_path / f"lm_{v}.jsonl", "-q", "--json")
        assert r.code == 0 and json.loads(r.out)["episodes"] == n, r.err
        r = navcot("build-sft", *d, *ver, "--tasks", "dap", "--out", tmp_path / f"sft_{v}.jsonl", "-q", "--json")
        assert r.code == 0 and json.loads(r.out)["episodes"] == n, r.err
        r = navcot("data", "random-walk", *d, *ver, "--out", tmp_path / f"walk_{v}.json")
        assert r.code == 0 and len(json.loads((tmp_path / f"walk_{v}.json").read_text())) == n, r.err
    card = json.loads((tmp_path / "sft_v1.jsonl.run.json").read_text())
    assert (
        card["settings"]["version"] == "v1"
        and "version" not in json.loads((tmp_path / "sft_None.jsonl.run.json").read_text())["settings"]
    )
    # Labels: v2 drops 39 of v1's val_seen instructions (the first at index 158), so v2's landmarks
    # label v2's episodes, and read as v1 they lack one: an error before anything is written.
    lab = ("label-imagination", *d, "--landmarks", tmp_path / "lm_None.jsonl", "--limit", 160, "-q", "--json")
    r = navcot(*lab, "--out", tmp_path / "lab_v2.jsonl")
    assert r.code == 0 and json.loads(r.out)["episodes"] == 160, r.err
    r = navcot(*lab, "--version", "v1", "--out", tmp_path / "lab_v1.jsonl")
    assert r.code == 1 and r.err.startswith("Error:") and not (tmp_path / "lab_v1.jsonl").exists(), r.err
