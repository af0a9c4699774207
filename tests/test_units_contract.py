import doctest

import pytest

import evaedge.units
from evaedge.contract import DEFAULT_SIZE_MULTIPLE, Contract, padded_size
from evaedge.errors import ContractError
from evaedge.units import parse_duration


def test_units_doctest():
    assert doctest.testmod(evaedge.units).failed == 0


@pytest.mark.parametrize("text", ["5 parsecs", "", "1.5us", "-5ms"])
def test_bad_durations(text):
    with pytest.raises(ValueError):
        parse_duration(text)


def _contract(**kw):
    base = dict(height=None, width=None, tau_us=5000, bins_per_window=11, normalization="bin",
                state_names=("ref", "h8"), state_shapes=("1,32,H/8,W/8", "1,16,H/8,W/8"),
                macs_per_step=1000, macs_resolution="240x320", params=12, preset="tiny")
    base.update(kw)
    return Contract(**base)


def test_contract_round_trip_and_resolve():
    c = _contract()
    back = Contract.from_metadata(c.to_metadata())
    assert back == c and back.dynamic
    assert back.state_shape("ref", 64, 96) == (1, 32, 8, 12)
    assert back.resolve_size(480, 346) == (480, 352)
    assert back.macs_at(480, 640) == 4000


def test_padded_size_is_the_one_size_rule():
    assert DEFAULT_SIZE_MULTIPLE == 32
    assert [padded_size(s) for s in (1, 32, 33, 346, 480)] == [32, 32, 64, 352, 480]
    assert padded_size(30, 8) == 32 and padded_size(0) == 0


def test_contract_refuses_foreign_and_broken():
    with pytest.raises(ContractError, match="not an evaedge step graph"):
        Contract.from_metadata({"producer": "x"})
    meta = _contract().to_metadata()
    meta["state_shapes"] = "1,32,H/8"
    with pytest.raises(ContractError, match="state"):
        Contract.from_metadata(meta)
    del meta["tau_us"]
    with pytest.raises(ContractError, match="tau_us"):
        Contract.from_metadata(meta)
