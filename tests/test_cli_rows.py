"""The capped-QP flags of every CLI that builds a ControllerConfig (--qp-rows KA,KO,
--neighbour-backend, --cell-capacity; jcbf.cli.common.add_qp_rows_arguments)."""

from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np
import pytest

from jcbf.cli import evaluate, rollout, sweep, train
from jcbf.cli.common import add_qp_rows_arguments, cli_main, controller_overrides_from_args
from jcbf.common.errors import InputError
from jcbf.config import ControllerConfig, TrainConfig
from jcbf.rollout import records

RANDOM = ["--scenario", "random", "--agents", "12", "--obstacles", "2"]


def _rollout(tmp_path, capsys, name, *extra):
    out = tmp_path / f"{name}.npz"
    code = rollout.main([*RANDOM, "--zeta", "1", "--eta", "1", "--max-steps", "5",
                         "--out", str(out), *extra])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    return json.loads(captured.out.strip().splitlines()[-1]), records.load_rollout(out)


# End to end on the CLI: `make test-slow`. The backends' agreement is unit-tested in
# test_tables.py (test_capped_team_rollout_dense_equals_cells) and test_neighbours.py.
@pytest.mark.slow
def test_rollout_with_capped_rows_dense_and_cells_agree(tmp_path, capsys):
    printed, dense = _rollout(tmp_path, capsys, "dense", "--qp-rows", "3,1")
    assert printed["steps"] == 5
    assert dense["positions"].shape == (6, 12, 2)
    assert dense["goals"].shape == (12, 2) and dense["obstacles"].shape == (2, 2)
    _, cells = _rollout(tmp_path, capsys, "cells", "--qp-rows", "3,1",
                        "--neighbour-backend", "cells", "--cell-capacity", "16")
    assert cells["positions"].shape == dense["positions"].shape
    assert np.allclose(cells["positions"], dense["positions"], atol=1e-4)


def _parser():
    parser = argparse.ArgumentParser(prog="tiny")
    add_qp_rows_arguments(parser)
    return parser


def test_overrides_only_for_given_flags():
    assert controller_overrides_from_args(_parser().parse_args([])) == {}
    fields = controller_overrides_from_args(_parser().parse_args(
        ["--qp-rows", "8,4", "--neighbour-backend", "cells", "--cell-capacity", "12"]))
    assert fields == {"qp_agent_rows": 8, "qp_obstacle_rows": 4,
                      "neighbour_backend": "cells", "cell_capacity": 12}
    assert ControllerConfig(**fields).qp_obstacle_rows == 4
    # A capped base (a saved run's) takes the backend flags without --qp-rows.
    assert controller_overrides_from_args(
        _parser().parse_args(["--neighbour-backend", "cells"]), base_capped=True) == {
        "neighbour_backend": "cells"}


@pytest.mark.parametrize("argv, flag", [
    (["--qp-rows", "0,1"], "--qp-rows"),
    (["--qp-rows", "3"], "--qp-rows"),
    (["--qp-rows", "a,b"], "--qp-rows"),
    (["--qp-rows", "3,1,2"], "--qp-rows"),
    (["--neighbour-backend", "cells"], "--neighbour-backend"),
    (["--cell-capacity", "8"], "--cell-capacity"),
])
def test_bad_rows_flags_name_the_flag(argv, flag):
    with pytest.raises(InputError) as err:
        controller_overrides_from_args(_parser().parse_args(argv))
    assert err.value.field == flag and str(err.value).startswith(flag)


def test_every_controller_cli_has_the_flags():
    for cli in (rollout, evaluate, sweep, train):
        text = cli.build_parser().format_help()
        for flag in ("--qp-rows", "--neighbour-backend", "--cell-capacity"):
            assert flag in text, (cli.__name__, flag)
        assert "--qp-rows KA,KO" in cli.__doc__, cli.__name__


def _train_config(argv, base=None):
    args = train.build_parser().parse_args([*argv, "--out", "unused"])
    return train.config_from_args(args, TrainConfig() if base is None else base)


def test_train_maps_qp_rows_into_its_controller():
    config = _train_config(["--scenario", "poc", "--qp-rows", "8,4"])
    assert config.controller.qp_agent_rows == 8
    assert config.controller.qp_obstacle_rows == 4
    assert config.controller.neighbour_backend == "dense"
    assert _train_config(["--scenario", "poc"]).controller.qp_agent_rows is None
    # Resume: no flag keeps the saved rows; a backend flag applies to the saved cap.
    saved = dataclasses.replace(TrainConfig(), controller=dataclasses.replace(
        TrainConfig().controller, qp_agent_rows=8, qp_obstacle_rows=4,
        neighbour_backend="cells"))
    assert _train_config(["--resume"], saved) == saved
    kept = _train_config(["--resume", "--neighbour-backend", "dense"], saved)
    assert kept.controller.neighbour_backend == "dense"
    assert kept.controller.qp_agent_rows == 8
    with pytest.raises(InputError) as err:
        _train_config(["--scenario", "poc", "--cell-capacity", "8"])
    assert err.value.field == "--cell-capacity"


def test_train_bad_cell_capacity_names_the_flag(tmp_path, capsys):
    code = train.main(["--scenario", "poc", "--qp-rows", "8,4", "--cell-capacity", "0",
                       "--out", str(tmp_path / "t")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert err.startswith("error: --cell-capacity must be an integer >= 1"), err
    assert not (tmp_path / "t").exists()


def test_config_fields_come_out_as_the_rows_flag(capsys):
    main = cli_main(lambda: ControllerConfig(qp_agent_rows=0, qp_obstacle_rows=1))
    assert main() == 2
    assert capsys.readouterr().err.startswith("error: --qp-rows must be an integer >= 1")
