"""`--config FILE` on every stage command: the command's options from a TOML, YAML or JSON file, or from a run
card navcot wrote (its `options`), the command line overriding the file.

    # finetune.toml
    model = "runs/demo/model"
    train = "runs/demo/sft_train.jsonl"
    max_steps = 2000
    lr = 3e-3

    navcot finetune --config finetune.toml --out runs/lr3e-3 --seed 1

Keys are the options' names as `--help` lists them, with `_` for `-` (`max_steps`; `max-steps` is taken too);
a repeated option takes a list. The file is read and every value checked as the command line checks it
(type, range, choices) before anything else: an unknown key, a wrong type or an out-of-range value is one
line naming the file and the key (for an unknown key, the nearest valid one). Every run card a stage writes
holds `options`: the options the run was given (on the command line or in a file; the defaults are the
navcot version's, which the card names too), so `navcot rollout --config OUT.episodes.jsonl.run.json --out
OTHER.json` replays a run.
"""

from __future__ import annotations

import difflib
from enum import Enum
from pathlib import Path
from typing import Annotated

import typer

SUFFIXES = (".toml", ".yaml", ".yml", ".json")


def read_config(path: Path, command, where: str = "the command") -> dict:
    """The command's parameter values in `path` (name -> value, a repeatable option's a tuple); `where`: the
    command as the user typed it, for messages."""
    from ..errors import NavcotError

    doc = _read_document(path)
    if not isinstance(doc, dict):
        raise NavcotError(f"{path}: expected a table of option names and values, got {type(doc).__name__}")
    if "navcot" in doc or ("command" in doc and "config" in doc):  # a run card: the options its run was given
        if not isinstance(doc.get("options"), dict):
            raise NavcotError(
                f"{path}: a run card without the options its run was given (written before navcot "
                "kept them): replay it from its command instead"
            )
        doc = doc["options"]
    params = {key_of(p): p for p in command.params if p.name != "config" and p.expose_value}
    names = {**{p.name: p for p in params.values()}, **params}  # `json` and its parameter's name `json_out`
    values = {}
    for key, value in doc.items():
        name = str(key).replace("-", "_")
        if name not in names:
            near = difflib.get_close_matches(name, params, n=1)
            hint = f"; did you mean '{near[0]}'?" if near else f"; it takes {', '.join(sorted(params))}"
            raise NavcotError(f"{path}: key '{key}' is not an option of {where}{hint}")
        param = names[name]
        if param.name in values:
            raise NavcotError(f"{path}: key '{key}' gives --{key_of(param).replace('_', '-')} a second time")
        values[param.name] = _one_shape(path, key, param, value)
    return values


def _one_shape(path: Path, key, param, value):
    """A list for a repeatable option (a lone value made one), one value for any other; a flag takes true or
    false and nothing else does (TOML's true would be the text 'True' or the number 1)."""
    from ..errors import NavcotError

    if param.multiple:
        return tuple(value) if isinstance(value, list) else (value,)
    if isinstance(value, (list, dict)):
        raise NavcotError(
            f"{path}: key '{key}': expected one value, got a {'list' if isinstance(value, list) else 'table'}"
        )
    flag = getattr(param, "type_descriptor", None) is not None and param.type_descriptor.annotation is bool
    if isinstance(value, bool) and not flag:
        raise NavcotError(f"{path}: key '{key}': expected a value, got {str(value).lower()} (a flag's value)")
    return value


def key_of(param) -> str:
    """A parameter's key in a config file: its long flag without the dashes (`--max-steps` -> max_steps)."""
    long = [o for o in getattr(param, "opts", ()) if o.startswith("--")]
    return long[0][2:].replace("-", "_") if long else param.name


def _read_document(path: Path):
    from ..errors import NavcotError
    from ..files.reads import parse_json

    if path.suffix not in SUFFIXES:
        raise NavcotError(f"--config {path}: expected a {', '.join(SUFFIXES)} file")
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise NavcotError(f"--config {path}: not found") from None
    except UnicodeDecodeError:
        raise NavcotError(f"--config {path}: not UTF-8 text") from None
    if path.suffix == ".json":
        return parse_json(text, path)
    if path.suffix == ".toml":
        import tomllib  # Python 3.11+

        try:
            return tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise NavcotError(f"{path}: not TOML ({e})") from None
    import yaml

    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise NavcotError(f"{path}: not YAML ({' '.join(str(e).split())})") from None


def _check_values(ctx, path: Path, values: dict) -> None:
    """Each value coerced as the command line's would be: a bad one is one line naming the file and key."""
    from ..errors import NavcotError

    params = {p.name: p for p in ctx.command.params}
    for name, value in values.items():
        param = params[name]
        try:  # as the command line's value is: coerced, then the option's own check
            param.process_value(ctx, value)
        except Exception as e:  # its message: a bad type, out of range, not a choice
            msg = " ".join(str(getattr(e, "message", None) or e).split()).replace("Value error, ", "")
            raise NavcotError(f"{path}: key '{name}': {msg}") from None


def _load_config(ctx, param, value):
    """Eager: before any other option is read, the file's values become the command's defaults."""
    if value is None or ctx.resilient_parsing:
        return value
    path = Path(value)
    values = read_config(path, ctx.command, ctx.command_path)
    _check_values(ctx, path, values)
    ctx.default_map = {**(ctx.default_map or {}), **values}
    return value


ConfigFile = Annotated[
    Path | None,
    typer.Option(
        "--config",
        help="Options from a TOML/YAML/JSON file or a navcot run card (keys: option names with _); the command line "
        "overrides it",
        is_eager=True,
        expose_value=False,
        callback=_load_config,
        metavar="FILE",
    ),
]


def _config_param():
    """The `--config` parameter as typer builds it (once; every command shares it)."""
    sketch = typer.Typer()

    @sketch.command()
    def _sketch(config: ConfigFile = None) -> None:  # pragma: no cover - never run
        pass

    return typer.main.get_command(sketch).params[0]


_PARAM = None


def add_config_option(command) -> None:
    """Give a stage command `--config` (groups and commands that take no options are left as they are)."""
    global _PARAM
    if hasattr(command, "commands"):
        for sub in command.commands.values():
            add_config_option(sub)
        return
    if command.name in NO_CONFIG or any(p.name == "config" for p in command.params):
        return
    _PARAM = _PARAM or _config_param()
    command.params.append(_PARAM)


NO_CONFIG = {"schema"}  # prints a format's schema: nothing to configure


def given_options(ctx) -> dict:
    """The running command's options the user gave (on the command line, in a --config file or the
    environment), as plain JSON values: what a run card's `config` holds."""
    try:  # typer >= 0.2x vendors its own click
        from typer._click.core import ParameterSource
    except ImportError:  # pragma: no cover
        from click.core import ParameterSource

    keys = {p.name: key_of(p) for p in ctx.command.params}
    out = {}
    for name, value in (ctx.params or {}).items():
        source = ctx.get_parameter_source(name)
        if source in (None, ParameterSource.DEFAULT) or value is None:
            continue
        out[keys.get(name, name)] = _plain(value)
    return out


def _plain(value):
    if isinstance(value, Enum):
        return value.value
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (str, int, float, bool)):
        return value
    return str(value)
