"""jaxmec.channel's max-SNR association and slot metrics on hand-made cases and against a brute force."""

from __future__ import annotations

import jax
import numpy as np
from channel_cases import HYP_SETTINGS, assert_close
from hypothesis import given
from hypothesis import strategies as st

from jaxmec import channel as C
from jaxmec.sim.reference import channel_np as R

_associate = jax.jit(C.associate_max_snr)


def _brute_force_association(snr, eligible, threshold):
    aps, vehicles = snr.shape
    out = np.zeros((aps, vehicles))
    for m in range(vehicles):
        best, best_snr = None, None
        for a in range(aps):
            if eligible[a, m] and snr[a, m] >= threshold and (best is None or snr[a, m] > best_snr):
                best, best_snr = a, snr[a, m]
        if best is not None:
            out[best, m] = 1.0
    return out


@HYP_SETTINGS
@given(
    data=st.data(),
    aps=st.integers(1, 5),
    vehicles=st.integers(1, 6),
    threshold=st.sampled_from([0.0, 1.0, 2.0]),
)
def test_association_properties(data, aps, vehicles, threshold):
    snr = np.array(
        data.draw(
            st.lists(
                st.sampled_from([0.0, 0.5, 1.0, 2.0, 3.0]),
                min_size=aps * vehicles,
                max_size=aps * vehicles,
            )
        ),
        dtype=np.float32,
    ).reshape(aps, vehicles)
    eligible = np.array(data.draw(st.lists(st.booleans(), min_size=aps * vehicles, max_size=aps * vehicles))).reshape(
        aps, vehicles
    )
    # Pad to a fixed [5, 6] shape (padding is ineligible) so that one compile serves all.
    snr_pad = np.zeros((5, 6), np.float32)
    snr_pad[:aps, :vehicles] = snr
    eligible_pad = np.zeros((5, 6), bool)
    eligible_pad[:aps, :vehicles] = eligible
    got_pad = np.asarray(_associate(snr_pad, eligible_pad, np.float32(threshold)))
    assert got_pad.dtype == np.float32
    assert np.all(got_pad[aps:] == 0.0) and np.all(got_pad[:, vehicles:] == 0.0)
    got = got_pad[:aps, :vehicles]
    np.testing.assert_array_equal(got, _brute_force_association(snr, eligible, threshold))
    candidate = eligible & (snr >= threshold)
    np.testing.assert_array_equal(got.sum(0), candidate.any(0).astype(np.float32))
    assert np.all(got[~candidate] == 0.0)


def test_association_hand_made():
    # APs: BS, UAV1, UAV2; vehicles: 6 columns.
    snr = np.array(
        [
            [5.0, 2.0, 3.0, 0.5, 9.0, 4.0],
            [1.0, 2.0, 3.0, 0.8, 9.0, 4.0],
            [7.0, 2.0, 1.0, 0.9, 9.0, 4.0],
        ],
        dtype=np.float32,
    )
    eligible = np.array(
        [
            [True, True, False, True, False, True],
            [True, True, True, True, False, True],
            [True, True, True, True, False, False],
        ]
    )
    want = np.array(
        [
            # col 0: UAV2 strongest; col 1: three-way tie -> BS; col 2: tie UAV1/UAV2 with
            # the BS ineligible -> UAV1; col 3: all below 0 dB; col 4: none eligible;
            # col 5: tie BS/UAV1 (UAV2 ineligible) -> BS.
            [0, 1, 0, 0, 0, 1],
            [0, 0, 1, 0, 0, 0],
            [1, 0, 0, 0, 0, 0],
        ],
        dtype=np.float32,
    )
    for m in (C, R):
        np.testing.assert_array_equal(np.asarray(m.associate_max_snr(snr, eligible, 1.0)), want)


def test_slot_metrics_hand_made():
    # 5 vehicle slots, slot 4 absent (its association and MOS must not count).
    mos = np.array([4.0, 2.0, 1.0, 3.0, 4.5], dtype=np.float32)
    present = np.array([True, True, True, True, False])
    assoc = np.array(
        [
            [1, 0, 0, 0, 0],  # BS serves vehicle 0
            [0, 1, 0, 1, 0],  # UAV1 serves vehicles 1 and 3
            [0, 0, 0, 0, 1],  # UAV2 serves only the absent vehicle 4
        ],
        dtype=np.float32,
    )
    want = {
        "mean_mos": 10.0 / 4,
        "total_mos": 10.0,
        "offloading_rate": 2.0 / 4,
        "uavs_offloading": 1.0,
        "outage_share": 1.0 / 4,  # vehicle 2
    }
    got_jax = C.slot_metrics(mos, present, assoc)
    got_np = R.slot_metrics(mos, present, assoc)
    for name, value in want.items():
        assert_close(getattr(got_jax, name), value, rtol=1e-6)
        assert_close(got_np[name], value, rtol=1e-12)
    # Nobody present: mean MOS 1, everything else 0.
    empty = C.slot_metrics(mos, np.zeros(5, bool), assoc)
    assert float(empty.mean_mos) == 1.0
    for name in ("total_mos", "offloading_rate", "uavs_offloading", "outage_share"):
        assert float(getattr(empty, name)) == 0.0
        assert float(R.slot_metrics(mos, np.zeros(5, bool), assoc)[name]) == 0.0


def _tied_table(seed: int, aps: int = 5, vehicles: int = 40) -> tuple[np.ndarray, np.ndarray]:
    """An SNR table from few distinct values (exact ties in most columns), some links ineligible and some
    below the threshold 1.0."""
    rng = np.random.default_rng(seed)
    snr = rng.choice([0.5, 1.0, 2.0, 4.0], (aps, vehicles)).astype(np.float32)
    return snr, rng.random((aps, vehicles)) < 0.7


@given(st.integers(0, 2**31 - 1))
@HYP_SETTINGS
def test_every_association_form_matches_the_definition(seed):
    """The env's running pass, the top-2 pass and the one-row replacement give the one-hot definition's
    association, ties to the lowest index included; the next-best AP is the association without the serving AP."""
    snr, ok = _tied_table(seed)
    want = np.asarray(C.associate_max_snr(snr, ok, 1.0))
    idx, sel = C.max_snr_access(snr[0], snr[1:], ok[0], ok[1:], 1.0)
    np.testing.assert_array_equal(np.asarray(C.access_one_hot(idx, snr.shape[0])), want)
    np.testing.assert_array_equal(np.asarray(sel), np.where(want.any(0), (snr * want).sum(0), 0.0))
    first, second = (np.asarray(x) for x in C.top2_access(snr, ok, 1.0))
    np.testing.assert_array_equal(first, np.asarray(idx))
    cols = np.arange(snr.shape[1])
    without = ok.copy()
    without[first[first >= 0], cols[first >= 0]] = False
    want2 = np.asarray(C.associate_max_snr(snr, without, 1.0))
    np.testing.assert_array_equal(second, np.where(want2.any(0), want2.argmax(0), -1))
    # Row k replaced by its own values: the association is unchanged, for every k.
    values = np.asarray(C.servable_snr(snr, ok, 1.0))
    hi_best, hi_idx = C.later_best_access(values[1:], 1)
    lo = (np.full(snr.shape[1], -1.0, np.float32), np.full(snr.shape[1], -1, np.int32))
    lo = C.join_below(*lo, values[0], 0)
    for k in range(snr.shape[0] - 1):
        got, _ = C.associate_with_row(*lo, values[k + 1], k + 1, hi_best[k], hi_idx[k])
        np.testing.assert_array_equal(np.asarray(got), np.asarray(idx))
        lo = C.join_below(*lo, values[k + 1], k + 1)
