"""`omnibench eval --option KEY=VALUE` reaches the adapter builders; malformed options fail clearly."""

import pytest

from omnibench.cli import build_parser
from omnibench.cli.eval import method_options
from omnibench.errors import InputError
from omnibench.methods import build_method


def _args(*extra):
    return build_parser().parse_args(["eval", "--method", "sgbm", "--data", "d", "--out", "o", *extra])


def test_options_are_passed_to_the_builder():
    opts = method_options(_args("--option", "sgbm_block_size=7", "--option", "rectification=pinhole"))
    assert opts["sgbm_block_size"] == "7" and opts["rectification"] == "pinhole"
    described = build_method("sgbm", **opts).describe()
    assert described["variant"] == "SGBM-3way bs7"
    assert "pinhole rectification" in described["notes"]
    assert build_method("sgbm").describe()["variant"] == "SGBM-3way bs9"


@pytest.mark.parametrize("bad", ["noequals", "=5", "device=cuda"])
def test_malformed_or_shadowing_options_fail_clearly(bad):
    with pytest.raises(InputError, match="--option"):
        method_options(_args("--option", bad))


def test_train_flags_reach_the_train_config():
    from omnibench.cli.train import config_from_args

    base = ["train", "--data", "d", "--out", "o"]
    cfg = config_from_args(build_parser().parse_args(base))
    assert cfg.loss_space == "metric" and cfg.huber_delta == 1.0 and cfg.augment == ("mirror", "color")
    cfg = config_from_args(build_parser().parse_args(base + ["--loss-space", "log", "--augment", "none"]))
    assert cfg.loss_space == "log" and cfg.huber_delta == 0.1 and cfg.augment == ()


def test_demo_cli_defaults_are_the_demo_config_defaults():
    from omnibench.workflows.demo import DemoConfig

    args = build_parser().parse_args(["demo"])
    d = DemoConfig()
    assert (args.epochs, args.batch_size, args.lr, args.train_minutes) == (d.epochs, d.batch_size, d.lr,
                                                                          d.train_minutes)
