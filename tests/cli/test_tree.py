"""The command tree: leaves, groups, and a command that is also a group (``evaluate``)."""

from __future__ import annotations

import pytest

import app.cli as cli


def test_every_command_resolves_and_documents_its_flags() -> None:
    for (group, name), (module, _) in cli.COMMANDS.items():
        argv = [name] if group is None else [group, name]
        parser = cli.build_parser([*argv, "--help"])
        add, run = cli._resolve(module)
        assert callable(add) and callable(run)
        with pytest.raises(SystemExit) as exc:
            parser.parse_args([*argv, "--help"])
        assert exc.value.code == 0


def test_a_command_with_subcommands_runs_either(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(cli.COMMANDS, ("evaluate", "scene-demo"), ("app.cli.scene", "demo"))
    sub = cli.build_parser(["evaluate", "scene-demo", "--out", "x"])
    args = sub.parse_args(["evaluate", "scene-demo", "--out", "x"])
    assert (args._target, str(args.out), args.preset) == ("app.cli.scene", "x", "paper")
    own = cli.build_parser(["evaluate", "--map", "m", "--out", "o"])
    args = own.parse_args(["evaluate", "--map", "m", "--out", "o"])
    assert (args._target, str(args.map)) == ("app.cli.evaluate", "m")
    with pytest.raises(SystemExit):  # the comparison's own flags are still required
        cli.build_parser(["evaluate"]).parse_args(["evaluate", "--map", "m"])
