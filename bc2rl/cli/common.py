"""What every command module of the command line shares: the typer app, the consoles, user errors, the
shared option helps and input checks."""

from __future__ import annotations

import os
from pathlib import Path

import typer
from rich.console import Console

from bc2rl.envs import TASKS, get_task
from bc2rl.envs.tasks import VARIANTS

app = typer.Typer(
    help="From keyboard demonstrations to a fine-tuned PPO policy on OpenManipulator-X valve tasks.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
#: Columns of the consoles when they write to a pipe or a file and COLUMNS is unset: rich's 80 would
#: cut tables ("join…"), and a log should keep every line whole.
PIPE_WIDTH = 240


def _console(stderr: bool = False) -> Console:
    c = Console(stderr=stderr)
    if not c.is_terminal and "COLUMNS" not in os.environ:
        c.width = PIPE_WIDTH
    return c


console = _console()
err_console = _console(stderr=True)

TASK_HELP = f"Task: {' | '.join(TASKS)}."
VARIANT_HELP = f"Task variant: {' | '.join(VARIANTS)} (random: valve position, handle angle, joint noise)."


def help_panels(panels: dict[str, tuple[str, ...]]):
    """A command's options grouped in its --help by purpose (typer's rich_help_panel): ``{panel: (parameter,
    ...)}``; the options named in no panel come first, under "Options". An unknown name is a programming
    error, raised at import."""
    def decorate(func):
        import inspect
        import typing

        from typer.models import OptionInfo

        hints = typing.get_type_hints(func, include_extras=True)
        infos = {}
        for name, param in inspect.signature(func).parameters.items():
            found = [param.default] + list(getattr(hints.get(name), "__metadata__", ()))
            infos[name] = next((i for i in found if isinstance(i, OptionInfo)), None)
        for panel, names in panels.items():
            for name in names:
                if infos.get(name) is None:
                    raise TypeError(f"{func.__name__} has no option {name!r} for the help panel {panel!r}")
                infos[name].rich_help_panel = panel
                if name in hints:  # typer re-reads a string annotation into new objects: hand it these
                    func.__annotations__[name] = hints[name]
        return func
    return decorate


class UserError(Exception):
    """A problem with the user's input: printed as one line, exit code 2."""


#: A run's settings file, in its folder: what ``--config`` takes to repeat the run.
SETTINGS_FILE = "config.yaml"
#: Parameters a settings file leaves out: where the run goes, whether it may replace one, the file itself.
NOT_SETTINGS = ("config", "overwrite", "resume")


def _load_settings(ctx: typer.Context, param, value: Path | None) -> Path | None:
    """--config's callback (eager, so before every other option): the file's settings become the
    command's defaults, so flags given beside it win."""
    if value is None or ctx.resilient_parsing:
        return value
    import yaml

    try:
        settings = yaml.safe_load(Path(value).read_text())
    except OSError as e:
        raise UserError(f"--config {value}: cannot read it ({e.strerror}); give a run's {SETTINGS_FILE}") from None
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise UserError(f"--config {value} is not YAML{where}: give a run's {SETTINGS_FILE}") from None
    if not isinstance(settings, dict):
        raise UserError(f"--config {value} must map settings to values, e.g. 'timesteps: 50000'")
    known = {p.name for p in ctx.command.params} - set(NOT_SETTINGS)
    unknown = sorted(set(settings) - known)
    if unknown:
        raise UserError(f"--config {value}: {', '.join(map(str, unknown))} is no setting of `{ctx.command.name}` "
                        f"(`python cli.py {ctx.command.name} --help` lists them)")
    ctx.default_map = {**(ctx.default_map or {}), **settings}
    return value


def _plain(value):
    """A parameter's value as YAML writes it plainly: paths as strings, tuples as lists."""
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def run_settings(folder: str | None = "out"):
    """Give a command ``--config FILE`` (a run's settings file; flags given beside it win) and, once it
    has finished, write every setting it ran with to SETTINGS_FILE in the run folder its ``folder``
    parameter names (None: nowhere), so ``--config RUN/config.yaml`` repeats the run. Apply it below
    ``help_panels``."""
    def decorate(func):
        import functools
        import inspect
        import typing

        hints = typing.get_type_hints(func, include_extras=True)
        signature = inspect.signature(func)
        option = typer.Option(None, "--config", help=f"A run's settings ({SETTINGS_FILE} in its folder) to start "
                              "from; flags given beside it win.", is_eager=True, callback=_load_settings,
                              dir_okay=False)
        extra = inspect.Parameter("config", inspect.Parameter.KEYWORD_ONLY, default=option, annotation=Path | None)

        @functools.wraps(func)
        def wrapper(*args, config: Path | None = None, **kwargs):
            result = func(*args, **kwargs)
            settings = {k: _plain(v) for k, v in kwargs.items() if k not in NOT_SETTINGS}
            out = Path(kwargs[folder]) if folder is not None else None
            if out is not None and out.is_dir():
                import yaml

                tmp = out / f".{SETTINGS_FILE}.tmp"
                tmp.write_text(yaml.safe_dump(settings, sort_keys=False))
                os.replace(tmp, out / SETTINGS_FILE)
            return result

        wrapper.__signature__ = signature.replace(parameters=[*signature.parameters.values(), extra])
        wrapper.__annotations__ = {**hints, "config": Path | None}
        return wrapper
    return decorate


@app.callback()
def _root() -> None:
    """From keyboard demonstrations to a fine-tuned PPO policy on OpenManipulator-X valve tasks."""


def check_style(style: str, flag: str) -> None:
    """Refuse an unknown expert operator style, naming the flag it came from."""
    from bc2rl.envs.experts import EXPERT_STYLES

    if style not in EXPERT_STYLES:
        raise UserError(f"unknown {flag} {style!r}: choose {' or '.join(EXPERT_STYLES)}")


def warm_start_options(target_entropy: float | None, value_pretrain: int | None) -> dict:
    """The warm-start preparations asked for, each unset one at its default (WARM_START_DEFAULTS)."""
    from bc2rl.rl.training import WARM_START_DEFAULTS

    given = {"target_entropy": target_entropy, "value_pretrain_epochs": value_pretrain}
    return {k: WARM_START_DEFAULTS[k] if v is None else v for k, v in given.items()}


def check_task(task: str, variant: str = "thesis") -> dict:
    try:
        return get_task(task).env_kwargs(variant)
    except ValueError as e:
        raise UserError(str(e)) from None


def parse_env_kwargs(text: str | None, task: str, variant: str) -> dict:
    """``--env-kwargs`` JSON, checked (names, types, limits; on top of the variant's options) without
    building an env, so a command refuses them before it writes anything."""
    return overlay_env_kwargs(text, task, check_task(task, variant))


def read_options_file(path: str, what: str) -> dict:
    """An env-options file (JSON or YAML, e.g. what ``sysid`` writes) as a dict, or a one-line UserError."""
    import yaml

    f = Path(path)
    if not f.is_file():
        raise UserError(f"{what}: no file {f}: give an env-options file (JSON or YAML)")
    try:
        data = yaml.safe_load(f.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as e:
        raise UserError(f"{what}: {f} is not JSON or YAML ({str(e).splitlines()[0]}): fix or regenerate it") from None
    if not isinstance(data, dict):
        raise UserError(f"{what}: {f} must hold an object of env options, e.g. {{\"actuator\": \"omx\"}}")
    return data


def overlay_env_kwargs(text: str | None, task: str, base: dict) -> dict:
    """``--env-kwargs`` JSON over ``base`` (a variant's or a model's env options), checked together
    without building an env; returns the given options alone."""
    import json

    from bc2rl.envs.options import check_env_options

    if not text:
        return {}
    if text.startswith("@"):
        kwargs = read_options_file(text[1:], "--env-kwargs")
    else:
        try:
            kwargs = json.loads(text)
        except json.JSONDecodeError as e:
            raise UserError(f"--env-kwargs is not JSON ({e.msg}): pass an object such as '{{\"observe_valve\": false}}' "
                            "or @FILE") from None
    if not isinstance(kwargs, dict):
        raise UserError("--env-kwargs must be a JSON object of env options, e.g. '{\"observe_valve\": false}'")
    try:
        check_env_options(task, {**base, **kwargs})
    except ValueError as e:
        raise UserError(f"--env-kwargs: {e}") from None
    return kwargs


# ---------------------------------------------------------------------------------------- PPO
PPO_OPTION_HELP = "(default: the preset's)"
MODEL_ENV_KWARGS_HELP = ("Env options over the model's (and --variant's), as JSON, e.g. '{\"friction\": 0.5}' "
                         "(docs/guide/tasks.md, \"Env options\", lists them).")
ENV_KWARGS_HELP = ("Env options on top of the variant's, as JSON, e.g. '{\"reward_mode\": \"sparse\"}' "
                   "(docs/guide/tasks.md, \"Env options\", lists them).")
STABILISER_HELP = "(default: off; docs/results/warm-start.md says why)"
BC_REG_WHEN_HELP = ("always | unfinished (only over a BC run cut short while its loss still fell, e.g. --epochs 1 "
                    "of bc: the term then finishes its training on the demonstrations).")
BC_LOSS_HELP = ("mse (the thesis: on action probabilities or Gaussian means) | nll (the demonstrated action's "
                "negative log-likelihood)")
CLASS_WEIGHTING_HELP = ("Discrete actions: none (as demonstrated) | sqrt | inverse: each frame weighed by its "
                        "demonstrated action's frequency to that power, so rare keys (the gripper's) count.")
BC_TERM_HELP = "(default: bc2rl.rl.training.STABILISER_DEFAULTS, BC's loss on the demonstrations; docs/results/warm-start.md says why)"
BC_REG_TARGET_HELP = ("what the BC term pulls toward: bc (the frozen BC policy's outputs) | demos (the demonstrated "
                      "actions: BC keeps training on them while PPO learns, as in DAPG).")
WARM_START_HELP = "(default: bc2rl.rl.training.WARM_START_DEFAULTS; docs/results/warm-start.md says why)"
RESIDUAL_TEMPERATURE_HELP = ("the base's logits are divided by this before the residual's are added "
                             "(below 1: rollouts keep closer to the base).")
RESIDUAL_STD_HELP = "the residual's initial standard deviation (the residual's mean starts at 0)."
VEC_ENV_HELP = ("auto (SubprocVecEnv when each env can have a core of its own, else DummyVecEnv) | dummy "
                "(every env in this process) | subproc.")
TORCH_THREADS_HELP = ("Torch threads while training (0: one beside env subprocesses, else torch's default; "
                      "docs/BENCHMARKS.md, \"PPO training throughput\").")
EVAL_MODE_HELP = ("Curves evaluate the stochastic policy (the one PPO trains) or the greedy one "
                  "(default: greedy, except on push-valve without observe_targets, where greedy policies stall).")

