"""One flag vocabulary: enumerated options are Choice types whose values are the library's own
lists, so the CLI cannot drift from what the library accepts."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from rhoguide.campaign.executors import BACKENDS
from rhoguide.cli import app
from rhoguide.cli._common import BackendChoice, DeviceChoice, Lateral, PresetChoice
from rhoguide.guidance.fnpeg import LATERAL_MODES
from rhoguide.learning.presets import TRAINING_PRESETS
from rhoguide.reproduce import STUDY_PRESETS


def test_choices_are_the_library_lists() -> None:
    assert {c.value for c in BackendChoice} == set(BACKENDS)
    assert {c.value for c in PresetChoice} == set(TRAINING_PRESETS) == set(STUDY_PRESETS)
    assert {c.value for c in Lateral} == set(LATERAL_MODES)
    # the values learning.train.resolve_device accepts
    assert {c.value for c in DeviceChoice} == {"auto", "cpu", "cuda"}


@pytest.mark.parametrize("args, option", [
    (["train", "--dataset", "x.nc", "--device", "gpu"], "--device"),
    (["train", "--dataset", "x.nc", "--preset", "fast"], "--preset"),
    (["curriculum", "--backend", "gpu"], "--backend"),
    (["reproduce", "--device", "tpu"], "--device"),
    (["reproduce", "--preset", "fast"], "--preset"),
])
def test_a_bad_choice_is_a_usage_error_naming_the_option(args: list[str], option: str) -> None:
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 2, r.output
    assert option in r.output and "Traceback" not in r.output


def test_shared_flags_are_spelled_one_way() -> None:
    """``--out``, ``--json``, ``--resume`` and ``--noise`` mean the same on every command that
    has them; no command spells them another way (``--noisy``, ``--output``, ``--as-json``)."""
    import typer.main

    group = typer.main.get_command(app)
    ctx = group.make_context("rhoguide", [], resilient_parsing=True)
    banned = {"--noisy", "--output", "--as-json", "--continue", "--restart"}
    for name in group.list_commands(ctx):
        cmd = group.get_command(ctx, name)
        flags = {o for p in cmd.params for o in getattr(p, "opts", [])}
        assert not flags & banned, (name, flags & banned)
