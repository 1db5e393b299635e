"""Every option of every command says what it does, and its default where it has one."""

from __future__ import annotations

import click
import pytest

from and_cli.build import main as and_build
from and_cli.train import main as and_train

COMMANDS = [(group, name) for group in (and_build, and_train) for name in group.commands]


def test_groups_show_defaults():
    for group in (and_build, and_train):
        assert group.context_settings.get("show_default") is True


@pytest.mark.parametrize(("group", "name"), COMMANDS, ids=[n for _, n in COMMANDS])
def test_every_option_has_help_and_its_default(group, name):
    command = group.commands[name]
    for param in command.params:
        if not isinstance(param, click.Option) or param.hidden:
            continue
        where = f"{name} {param.opts[0]}"
        assert param.help and len(param.help) > 8, f"{where} has no help text"
        if param.is_flag or param.to_info_dict().get("default") is not None:
            continue  # flags read off; click prints the other defaults ([default: ...])
        if param.required or param.multiple:
            continue
        # No default value: the help says what happens when the option is left out.
        text = param.help.lower()
        words = ("default", "instead", "with --", "needs --", "without it")
        assert any(w in text for w in words), (
            f"{where}: help does not say what leaving it out does: {param.help!r}"
        )


@pytest.mark.parametrize(("group", "name"), COMMANDS, ids=[n for _, n in COMMANDS])
def test_no_option_shows_a_range_of_none(group, name):
    """An option without bounds shows none (click would print ``x<=None``)."""
    ctx = click.Context(group.commands[name], info_name=name)
    text = group.commands[name].get_help(ctx)
    assert "None]" not in text and "x<=None" not in text, text


def test_ray_address_help_names_its_timeout_variable():
    """`run --ray-address`'s help gives the variable that bounds the wait, and its default
    as the code has it."""
    from click.testing import CliRunner

    from and_dataset.core.executors import RAY_CONNECT_TIMEOUT_S

    out = " ".join(CliRunner().invoke(and_build, ["run", "--help"]).output.split())
    assert f"$AND_RAY_CONNECT_TIMEOUT_S seconds (default {RAY_CONNECT_TIMEOUT_S:g})" in out
