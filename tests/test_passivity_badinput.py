"""Non-finite sensor values: both twins output the documented safe command (u = 0), flag it, never emit a NaN,
keep the tanks and recover on the next good sample."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from atp_warp.control.passivity.controller_np import FLAG_BAD_INPUT, FLAG_BAD_RESULT, PassivityControllerNP, Sensors
from atp_warp.control.passivity.gains import load_gains, load_tanks

DT = 1e-3


def _sample(k: int) -> Sensors:
    q = 0.2 * np.sin(0.01 * k + np.arange(5))
    qd = 0.3 * np.cos(0.01 * k + np.arange(5))
    return Sensors(q=q, qd=qd, theta=q[2:] + 0.05, theta_dot=qd[2:], tau_e=-0.5 * np.ones(5), tau_d=-0.6 * np.ones(5),
                   M=np.diag([0.5, 0.45, 0.03, 0.06, 0.01]), C=np.zeros((5, 5)), g=np.ones(5), tau_f_hat=np.zeros(3))


BAD = [("q", 1, np.nan), ("qd", 4, np.inf), ("theta", 0, -np.inf), ("theta_dot", 2, np.nan), ("tau_e", 3, np.nan),
       ("tau_d", 0, np.inf), ("M", (1, 1), np.nan), ("C", (0, 4), np.inf), ("g", 2, np.nan),
       ("tau_f_hat", 1, np.nan)]


def _corrupt(x: Sensors, field, idx, val) -> Sensors:
    arr = np.array(getattr(x, field), dtype=float)
    arr[idx] = val
    return dataclasses.replace(x, **{field: arr})


def _all_finite(cmd) -> bool:
    return all(np.all(np.isfinite(np.asarray(v, float))) for v in
               (cmd.u, cmd.theta_d, cmd.F_f_bar, cmd.q_hat_dot_bar, cmd.tank, cmd.storage))


@pytest.mark.parametrize("field, idx, val", BAD)
def test_numpy_safe_command_on_non_finite_input(field, idx, val):
    c = PassivityControllerNP(load_gains("exo"), load_tanks(), DT)
    for k in range(20):
        c.step(_sample(k))
    H = (c.H_f, c.H_o)
    state = c.eta_q.copy()
    out = c.step(_corrupt(_sample(20), field, idx, val))
    assert out.flags == FLAG_BAD_INPUT and _all_finite(out)
    assert np.all(out.u == 0.0)
    assert (out.tank[0], out.tank[1]) == H and (c.H_f, c.H_o) == H  # tanks kept, not refilled
    np.testing.assert_array_equal(c.eta_q, state)  # state untouched
    nxt = c.step(_sample(21))
    assert nxt.flags == 0 and _all_finite(nxt) and np.any(nxt.u != 0)


def test_numpy_singular_mass_matrix_is_a_bad_result():
    c = PassivityControllerNP(load_gains("exo"), load_tanks(), DT)
    out = c.step(dataclasses.replace(_sample(0), M=np.zeros((5, 5))))
    assert out.flags == FLAG_BAD_RESULT and np.all(out.u == 0) and _all_finite(out)


def test_warp_safe_command_per_world():
    from atp_warp.control.passivity.controller_warp import PassivityController

    n = len(BAD) + 2
    wc = PassivityController(load_gains("exo"), load_tanks(), n, device="cpu")
    X, Y = wc.input(), wc.output()
    ports = {"q": "q", "qd": "qd", "theta": "theta", "theta_dot": "theta_dot", "tau_e": "tau_e", "tau_d": "tau_d",
             "M": "mass_matrix", "C": "coriolis_matrix", "g": "gravity", "tau_f_hat": "tau_f_hat"}

    def feed(rows):
        for f, port in ports.items():
            getattr(X, port).assign(np.stack([np.asarray(getattr(r, f), np.float32) for r in rows]))

    for k in range(20):
        feed([_sample(k)] * n)
        wc.step(inputs=X, outputs=Y, dt=DT)
    H_before = wc.H_f.numpy().copy()
    rows = [_corrupt(_sample(20), *b) for b in BAD]
    rows += [dataclasses.replace(_sample(20), M=np.zeros((5, 5))), _sample(20)]  # singular M; one healthy world
    feed(rows)
    wc.step(inputs=X, outputs=Y, dt=DT)
    flags = Y.flags.numpy()
    np.testing.assert_array_equal(flags, [1] * len(BAD) + [2, 0])
    for name in ("u", "theta_d", "F_f_bar", "q_hat_dot_bar", "tank", "storage"):
        assert np.all(np.isfinite(getattr(Y, name).numpy())), name
    assert np.all(Y.u.numpy()[:-1] == 0) and np.any(Y.u.numpy()[-1] != 0)
    np.testing.assert_array_equal(wc.H_f.numpy()[:-1], H_before[:-1])
    feed([_sample(21)] * n)
    wc.step(inputs=X, outputs=Y, dt=DT)
    assert np.all(Y.flags.numpy() == 0) and np.all(np.isfinite(Y.u.numpy()))
    assert wc.is_graphable()
