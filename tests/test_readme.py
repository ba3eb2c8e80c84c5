"""Every command the README shows runs as written, and each entry point's --help is honest.

Each README command line is parsed with Hydra's own command-line parser (a misplaced ``-m`` fails
as it does on the command line) and override grammar, then its config is composed and converted
to the entry point's schema (a missing or misspelt key fails). Nothing long runs.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra._internal.utils import get_args_parser
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import open_dict

from mtorch.config import CONF_DIR, EvalConfig, TrainConfig, to_typed
from mtorch.eval import report
from mtorch.reproduce import ReproduceConfig

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
APPS = {"train": TrainConfig, "eval": EvalConfig, "reproduce": ReproduceConfig}
"""Each console script's primary config (conf/<name>.yaml) and its schema."""


def readme_commands() -> list[str]:
    """Every command in the README's ``bash`` blocks, one per ``&&``-separated part of a line."""
    commands, inside = [], False
    for line in README.read_text().splitlines():
        if line.startswith("```"):
            inside = line.strip() == "```bash"
            continue
        if inside and line.strip() and not line.lstrip().startswith("#"):
            commands += [part.strip() for part in line.split("&&")]
    return commands


def entry_point(command: str) -> tuple[str | None, list[str]]:
    """(app, argv) of a command: ``mtorch-<app>``, ``.venv/bin/mtorch-<app>`` or
    ``python -m mtorch.<app>`` (app ``report`` for ``mtorch.eval.report``); (None, argv) for
    other commands (venv, pip, pytest)."""
    words = shlex.split(command, comments=True)
    program = Path(words[0]).name
    if program.startswith("mtorch-"):
        return program.removeprefix("mtorch-"), words[1:]
    if program.startswith("python") and words[1:2] == ["-m"] and words[2].startswith("mtorch."):
        module = words[2].removeprefix("mtorch.")
        return ("report" if module == "eval.report" else module), words[3:]
    return None, words


def _help(app: str) -> str:
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name=app, return_hydra_config=True)
    return cfg.hydra.help.template


COMMANDS = readme_commands()


def test_readme_shape():
    lines = README.read_text().splitlines()
    assert len(lines) <= 150, f"README.md has {len(lines)} lines"
    assert lines[3].startswith("python3 -m venv ") and lines[3].endswith("mtorch-reproduce")
    # .ci/run runs the first line of this form: keep it
    assert re.fullmatch(r"python3 -m venv .*pytest", lines[4])
    assert report.README_BEGIN in README.read_text() and report.README_END in README.read_text()
    for page in [README, *(REPO / "docs").glob("*.md")]:
        assert "../shared" not in page.read_text(), f"{page.name} points outside the repo"


def test_every_console_script_appears():
    apps = {entry_point(c)[0] for c in COMMANDS}
    assert {"train", "eval", "reproduce", "report"} <= apps


@pytest.mark.parametrize(
    "command", [c for c in COMMANDS if entry_point(c)[0] in APPS], ids=lambda c: c[:60]
)
def test_readme_command_composes(command):
    assert_composes(command)


def help_examples() -> list[str]:
    """The example commands of each entry point's --help."""
    commands = []
    for app in APPS:
        examples = _help(app).split("== Examples ==")[1].split("==")[0]
        lines = [line.strip() for line in examples.splitlines()]
        commands += [line for line in lines if line.startswith("mtorch-")]
    return commands


@pytest.mark.parametrize("command", help_examples(), ids=lambda c: c[:60])
def test_help_example_composes(command):
    assert_composes(command)


def assert_composes(command: str) -> None:
    """``command`` parses as its console script would parse it, and its config composes and
    passes the schema (one job of a sweep)."""
    app, argv = entry_point(command)
    try:
        args = get_args_parser().parse_args(argv)  # what the console script's argparse does
    except SystemExit:
        pytest.fail(f"Hydra's command line rejects `{command}` (is -m between overrides?)")
    overrides = OverridesParser.create().parse_overrides(args.overrides)
    if not args.multirun:
        assert not any(o.is_sweep_override() for o in overrides), f"`{command}` sweeps without -m"
    # one job of a sweep: the first value of each swept key
    single = [
        f"{o.get_key_element()}={next(o.sweep_string_iterator())}"
        if o.is_sweep_override()
        else o.input_line
        for o in overrides
    ]
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name=app, overrides=single, return_hydra_config=True)
    with open_dict(cfg):
        del cfg["hydra"]
    to_typed(cfg, APPS[app])  # unknown keys and bad values fail here


def test_readme_report_command_parses():
    (command,) = [c for c in COMMANDS if entry_point(c)[0] == "report"]
    args = report.parser().parse_args(entry_point(command)[1])
    assert (REPO / args.reference / "results.csv").is_file()


def test_the_misplaced_multirun_flag_is_caught():
    with pytest.raises(SystemExit):
        get_args_parser().parse_args(["+sweep=train", "-m", "hydra/launcher=local_parallel"])


# --------------------------------------------------------------------------------------------
# --help
# --------------------------------------------------------------------------------------------

GROUPS = {
    "train": {
        "method": "method",
        "algo": "algo",
        "env": "env",
        "sweep": "+sweep",
        "search": "+search",
    },
    "eval": {"grid": "grid@grids.A", "env": "env", "method": "methods"},
    "reproduce": {"preset": "preset"},
}
"""The config groups each --help lists (conf/<group>/ -> how the help names it)."""


@pytest.mark.parametrize("app", sorted(GROUPS))
def test_help_lists_the_groups_that_apply(app):
    text = _help(app)
    assert text.startswith(f"mtorch-{app}: ") and "_schema" not in text
    examples = text.split("== Examples ==")[1].split("==")[0]
    assert 3 <= sum(line.strip().startswith(f"mtorch-{app}") for line in examples.splitlines()) <= 5
    groups = text.split("== Config groups")[1].split("\n==")[0]
    entries: list[str] = []  # one per group: its line and the more indented lines after it
    for line in groups.splitlines()[1:]:
        if re.match(r"  \S", line):
            entries.append(line.strip())
        elif line.startswith("   ") and entries:
            entries[-1] += " " + line.strip()
    for group, name in GROUPS[app].items():
        line = " ".join(entry for entry in entries if entry.startswith(name))
        assert line, f"--help of mtorch-{app} does not list {name}"
        options = {p.stem for p in (Path(CONF_DIR) / group).glob("*.yaml")}
        if app == "train" and group == "method":  # only learned methods train
            options = {"ours", "local", "nocom", "nodynamics"}
        missing = {o for o in options if not re.search(rf"\b{o}\b", line)}
        assert not missing, f"--help of mtorch-{app} does not list {name} options {missing}"
    if app == "train":
        launchers = {p.stem for p in (Path(CONF_DIR) / "hydra" / "launcher").glob("*.yaml")}
        assert all(re.search(rf"\b{name}\b", groups) for name in launchers)


def test_relative_links_resolve():
    """Every relative link of the README, docs/ and the published pages under
    outputs/reference/ names a file or folder of the repo."""
    published = sorted((REPO / "outputs" / "reference").rglob("*.md"))
    for page in [README, *sorted((REPO / "docs").glob("*.md")), *published]:
        for target in re.findall(r"\]\(([^)]+)\)", page.read_text()):
            if target.startswith(("http://", "https://", "#")):
                continue
            path = (page.parent / target.split("#")[0]).resolve()
            assert path.exists(), f"{page.relative_to(REPO)} links to missing {target}"
