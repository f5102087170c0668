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
