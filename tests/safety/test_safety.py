"""SafetySet and the envelope against closed forms and invariants."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from cogrun.safety import EnvelopeError, SafetySet, safety_envelope

INF = math.inf

# Real-DRL cart-pole (docs/DESIGN.md): state [x, ẋ, θ, θ̇], T = 1/30
A_CARTPOLE = [[1, 0.0333, 0, 0], [0, 1, -0.0565, 0], [0, 0, 1, 0.0333], [0, 0, 0.898, 1]]
B_CARTPOLE = [0, 0.0334, 0, -0.0783]
CARTPOLE_BOX = SafetySet(torch.eye(4), [-0.9, -100, -0.8, -100], [0.9, 100, 0.8, 100],
                         names=["x", "x_dot", "theta", "theta_dot"])


def sphere_points(P: torch.Tensor, center: torch.Tensor, n: int = 4000, seed: int = 0):
    """Points on the ellipsoid boundary (y − c)ᵀP(y − c) = 1 (P positive definite)."""
    g = torch.Generator().manual_seed(seed)
    u = torch.randn(n, P.shape[0], generator=g, dtype=torch.float64)
    u = u / u.norm(dim=1, keepdim=True)
    L = torch.linalg.cholesky(torch.linalg.inv(P))
    return center + u @ L.T


# --------------------------------------------------------------------------- SafetySet
def test_membership_and_margins_two_and_one_sided():
    S = SafetySet([[1.0, 0.0], [0.0, 1.0]], [1.2, -0.15], [INF, 0.15], names=["d_min", "dh"])
    y = torch.tensor([[2.0, 0.0], [1.2, 0.15], [1.0, 0.0], [3.0, -0.3], [float("nan"), 0.0]],
                     dtype=torch.float64)
    assert S.contains(y).tolist() == [True, True, False, False, False]
    m = S.row_margins(y[:4])
    assert m[0].tolist() == pytest.approx([0.8, 1.0])  # metres for d_min, half-widths for dh
    assert m[1].tolist() == pytest.approx([0.0, 0.0])
    assert m[3].tolist() == pytest.approx([1.8, -1.0])
    assert S.margin(y[:4]).tolist() == pytest.approx([0.8, 0.0, -0.2, -1.0])
    assert S.violated(y[3]) == ["dh"]
    assert S.contains(y.reshape(5, 1, 2)).shape == (5, 1)


def test_non_finite_states_are_never_inside():
    """A state entry of ±inf or NaN is refused (C·y is not defined for it: inf·0 is NaN), so a
    sensor must report its maximum range, not inf, when it sees nothing."""
    S = SafetySet([[1.0, 0.0], [0.0, 1.0]], [1.2, -1.0], [INF, 1.0])
    y = torch.tensor([[INF, 0.0], [float("nan"), 0.0], [30.0, 0.0]], dtype=torch.float64)
    assert S.contains(y).tolist() == [False, False, True]
    assert not bool((S.margin(y[:2]) >= 0).any())


def test_an_infinite_state_is_outside_even_where_no_zero_turns_it_into_nan():
    """inf·0 makes C·y NaN for most C; a column without a zero would give ±inf instead, and
    inf − (−inf) a margin of inf: the state is refused explicitly, on both paths."""
    S = SafetySet([[1.0]], [0.0], [INF])
    for y in ([INF], [-INF], [float("nan")]):
        assert not bool(S.contains(torch.tensor(y)))
        assert math.isnan(float(S.margin(torch.tensor(y))))
        assert math.isnan(S.margin_single(np.array(y)))
    assert S.margin_single([2.0]) == 2.0


def test_the_one_robot_margin_equals_the_batched_margin():
    """margin_single (plain floats, the fast loop's check) against margin (torch), on random
    sets with zeros in C, one- and two-sided rows, and states with NaN or inf entries."""
    rng = np.random.default_rng(7)
    for _ in range(200):
        p, n = rng.integers(1, 5), rng.integers(1, 6)
        C = rng.normal(size=(p, n)) * (rng.random((p, n)) < 0.6)
        C[np.arange(p), rng.integers(0, n, p)] = rng.choice([-1.0, 1.0, 2.5], p)  # no zero row
        lower = rng.uniform(-2.0, 0.0, p)
        upper = rng.uniform(0.0, 2.0, p)
        lower[rng.random(p) < 0.3] = -INF
        upper[rng.random(p) < 0.3] = INF
        S = SafetySet(C, lower, upper)
        for _ in range(10):
            y = rng.normal(size=n) * 2
            if rng.random() < 0.15:
                y[rng.integers(n)] = rng.choice([np.nan, INF, -INF])
            batched = float(S.margin(torch.as_tensor(y)))
            one = S.margin_single(y)
            if math.isnan(batched):
                assert math.isnan(one)
            else:
                assert one == pytest.approx(batched, rel=1e-12, abs=1e-12)
    with pytest.raises(ValueError, match="3 entries"):
        SafetySet(torch.eye(2), [-1, -1], [1, 1]).margin_single(np.zeros(3))


def test_inputs_may_be_lists_numpy_or_torch():
    a = SafetySet([[1.0, 2.0]], [-1.0], [1.0])
    b = SafetySet(np.array([[1.0, 2.0]]), np.array([-1.0]), np.array([1.0]))
    c = SafetySet(torch.tensor([[1.0, 2.0]]), torch.tensor([-1.0]), torch.tensor([1.0]))
    y = torch.tensor([[0.1, 0.2], [1.0, 1.0]])
    assert a.contains(y).tolist() == b.contains(y).tolist() == c.contains(y).tolist()


@pytest.mark.parametrize("args, match", [
    (([[1.0, 0.0]], [1.0], [0.0]), r"lower > upper for rows \[0\]"),
    (([[1.0, 0.0]], [0.0, 1.0], [1.0]), "lower has 2 entries"),
    (([[1.0, float("nan")]], [0.0], [1.0]), "C contains NaN"),
    (([[1.0, 0.0]], [INF], [INF]), "empty"),
])
def test_bad_sets_are_named(args, match):
    with pytest.raises(ValueError, match=match):
        SafetySet(*args)


def test_state_of_the_wrong_size_is_refused():
    with pytest.raises(ValueError, match="expects 2"):
        SafetySet(torch.eye(2), [-1, -1], [1, 1]).contains(torch.zeros(3))


# --------------------------------------------------------------------------- envelope
def test_box_gives_the_closed_form_by_both_routes():
    S = SafetySet(torch.eye(3), [-1.0, -2.0, 0.0], [1.0, 2.0, 4.0])
    Cbar = torch.diag(torch.tensor([1.0, 0.5, 0.5], dtype=torch.float64))
    expected = Cbar.T @ Cbar
    closed = safety_envelope(S)
    solved = safety_envelope(S, closed_form=False)
    assert torch.allclose(closed.P, expected)
    assert torch.allclose(solved.P, expected, atol=1e-6)
    assert solved.solver in ("CLARABEL", "SCS")
    assert torch.allclose(closed.center, torch.tensor([0.0, 0.0, 2.0], dtype=torch.float64))
    # energy is centred: the middle of the box has η = 0, a corner of a face η = 1
    assert float(closed.eta(torch.tensor([0.0, 0.0, 2.0]))) == 0.0
    assert float(closed.energy(torch.tensor([1.0, 0.0, 2.0]))) == pytest.approx(1.0)
    assert float(closed.eta(torch.tensor([5.0, 0.0, 2.0]))) == 1.0


def test_fewer_rows_than_states_leaves_free_directions_at_zero():
    S = SafetySet([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 2.0, 0.0]], [-1.0, -1.0], [1.0, 1.0])
    for env in (safety_envelope(S), safety_envelope(S, closed_form=False)):
        assert env.info["free_directions"] == 2
        assert torch.allclose(env.P, torch.diag(torch.tensor(
            [1.0, 0.0, 4.0, 0.0], dtype=torch.float64)), atol=1e-6)
        # moving along a free direction costs no energy
        assert float(env.energy(torch.tensor([0.0, 1e6, 0.0, -1e6]))) == pytest.approx(0, abs=1e-3)


def test_more_rows_than_states_ellipsoid_stays_inside():
    # a hexagon-like polytope in 2-D: x, y and x + y bounded
    S = SafetySet([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]], [-1.0, -1.0, -1.0], [1.0, 1.0, 1.0])
    lmi = safety_envelope(S)
    rows = safety_envelope(S, inscribed="rows")
    for env in (lmi, rows):
        pts = sphere_points(env.P, env.center)
        assert bool(S.contains(pts * (1 - 1e-6)).all())
        assert env.info["max_normalised_row"] <= 1 + 1e-6
    # the row-wise program touches the boundary and has at least the paper LMI's volume
    assert rows.info["max_normalised_row"] == pytest.approx(1.0, abs=1e-5)
    assert torch.det(rows.P) <= torch.det(lmi.P) + 1e-9


def test_real_drl_cartpole_envelope_is_invariant_under_its_gain():
    env = safety_envelope(CARTPOLE_BOX, A=A_CARTPOLE, B=B_CARTPOLE, alpha=0.849, beta=0.002)
    A = torch.tensor(A_CARTPOLE, dtype=torch.float64)
    B = torch.tensor(B_CARTPOLE, dtype=torch.float64).reshape(4, 1)
    P, F = env.P, env.F
    assert F.shape == (1, 4)
    closed = A + B @ F
    lyap = closed.T @ P @ closed - 0.849 * P
    assert float(torch.linalg.eigvalsh(lyap).max()) <= 1e-6 * float(P.abs().max())
    # the ellipsoid lies inside the box, and the input bound |F y|² ≤ 1/β holds on it
    pts = sphere_points(P, env.center)
    assert bool(CARTPOLE_BOX.contains(pts).all())
    u2 = ((pts - env.center) @ F.T).square().max()
    assert float(u2) <= (1 / 0.002) * (1 + 1e-5)
    # closed-loop rollouts from the boundary shrink by at least α per step
    y = pts[:200] - env.center
    e0 = env.energy(y + env.center)
    for _ in range(30):
        y = y @ closed.T
        e1 = env.energy(y + env.center)
        assert bool((e1 <= 0.849 * e0 * (1 + 1e-6) + 1e-12).all())
        e0 = e1


def test_the_same_program_is_solved_once_per_process(monkeypatch, tmp_path):
    import cogrun.safety.envelope as safety

    monkeypatch.setenv("COGRUN_CACHE_DIR", str(tmp_path))  # nothing stored by other tests
    calls = []
    solve = safety._envelope_dynamic

    def counted(*args):
        calls.append(args[3:5])  # (alpha, beta)
        return solve(*args)

    monkeypatch.setattr(safety, "_envelope_dynamic", counted)
    monkeypatch.setattr(safety, "_SOLVED", {})
    first = safety_envelope(CARTPOLE_BOX, A=A_CARTPOLE, B=B_CARTPOLE, alpha=0.849, beta=0.002)
    first.P[0, 0] = -1.0  # a user's edit of one envelope never reaches the next one
    again = safety_envelope(CARTPOLE_BOX, A=np.array(A_CARTPOLE), B=B_CARTPOLE, alpha=0.849,
                            beta=0.002)
    assert calls == [(0.849, 0.002)] and again.info["cached"] and not first.info["cached"]
    cbar = np.diag([1 / 0.9, 1 / 100, 1 / 0.8, 1 / 100])  # the box's normalised rows
    fresh = solve(cbar, [np.array(A_CARTPOLE, dtype=float)],
                  [np.array(B_CARTPOLE, dtype=float).reshape(4, 1)], 0.849, 0.002,
                  ("CLARABEL", "SCS"), 1e-6, "lmi")
    assert torch.allclose(again.P, torch.as_tensor(fresh[0])) and again.P[0, 0] > 0
    assert torch.allclose(again.F, torch.as_tensor(fresh[1]))
    other = safety_envelope(CARTPOLE_BOX, A=A_CARTPOLE, B=B_CARTPOLE, alpha=0.9, beta=0.002)
    assert calls[-1] == (0.9, 0.002) and not other.info["cached"]  # other data: solved again
    with pytest.raises(EnvelopeError):  # a failed program is never stored: it fails again
        safety_envelope(SafetySet(torch.eye(2), [-1.0, -1.0], [1.0, 1.0]),
                        A=[[1.5, 0.0], [0.0, 0.5]], B=[[0.0], [1.0]], alpha=0.9)
    assert len(safety._SOLVED) == 2


def _counting_solves(monkeypatch):
    """``_envelope_dynamic`` counted, and the in-process store emptied (a new process)."""
    import cogrun.safety.envelope as safety

    calls = []
    solve = safety._envelope_dynamic

    def counted(*args):
        calls.append(args[3])
        return solve(*args)

    monkeypatch.setattr(safety, "_envelope_dynamic", counted)
    monkeypatch.setattr(safety, "_SOLVED", {})
    return calls, lambda: monkeypatch.setattr(safety, "_SOLVED", {})


def test_a_solved_program_is_kept_on_disk_checked_and_never_trusted(monkeypatch, tmp_path):
    """A new process loads the stored solution (the same P and F to the bit) instead of solving;
    a damaged file, or one whose gain fails the Lyapunov check or whose P leaves the set or is
    not positive definite, is solved again and rewritten;
    COGRUN_CACHE_DIR=off keeps nothing."""
    monkeypatch.setenv("COGRUN_CACHE_DIR", str(tmp_path))
    calls, new_process = _counting_solves(monkeypatch)
    program = {"A": A_CARTPOLE, "B": B_CARTPOLE, "alpha": 0.849, "beta": 0.002}
    first = safety_envelope(CARTPOLE_BOX, **program)
    files = list((tmp_path / "envelopes").glob("*.npz"))
    assert len(calls) == 1 and len(files) == 1 and not first.info["cached"]
    new_process()
    again = safety_envelope(CARTPOLE_BOX, **program)
    assert len(calls) == 1 and again.info["cached"]
    assert torch.equal(again.P, first.P) and torch.equal(again.F, first.F)
    assert again.info["lyapunov_max_eig"] == first.info["lyapunov_max_eig"]
    # a gain that no longer makes the ellipsoid decrease: solved again, the file rewritten
    with np.load(files[0]) as data:
        stored = dict(data)
    np.savez(files[0], **{**stored, "F": stored["F"] * 30})
    new_process()
    third = safety_envelope(CARTPOLE_BOX, **program)
    assert len(calls) == 2 and not third.info["cached"] and torch.equal(third.F, first.F)
    with np.load(files[0]) as data:
        assert np.array_equal(data["F"], stored["F"])
    # a P that leaves the set (scaled: the Lyapunov check alone passes it) or is not positive
    # definite: solved again, never an error and never taken
    for damaged in (stored["P"] * 0.01, -stored["P"]):
        np.savez(files[0], **{**stored, "P": damaged})
        new_process()
        solved_again = safety_envelope(CARTPOLE_BOX, **program)
        assert not solved_again.info["cached"] and torch.equal(solved_again.P, first.P)
    assert len(calls) == 4
    files[0].write_bytes(b"not an npz file")  # damaged: solved again
    new_process()
    assert torch.equal(safety_envelope(CARTPOLE_BOX, **program).P, first.P) and len(calls) == 5
    monkeypatch.setenv("COGRUN_CACHE_DIR", "off")
    new_process()
    safety_envelope(CARTPOLE_BOX, **{**program, "alpha": 0.9})
    assert len(calls) == 6 and len(list((tmp_path / "envelopes").glob("*.npz"))) == 1


def test_envelope_errors_name_the_problem():
    one_sided = SafetySet([[1.0, 0.0], [0.0, 1.0]], [1.2, -1.0], [INF, 1.0],
                          names=["d_min", "v"])
    with pytest.raises(ValueError, match=r"\['d_min'\] are one-sided"):
        safety_envelope(one_sided)
    env = safety_envelope(one_sided, rows=[1])  # the envelope on the bounded row only
    assert env.info["free_directions"] == 1
    with pytest.raises(ValueError, match="both A and B"):
        safety_envelope(CARTPOLE_BOX, A=A_CARTPOLE)
    with pytest.raises(ValueError, match="A must be"):
        safety_envelope(CARTPOLE_BOX, A=np.eye(3), B=B_CARTPOLE)
    with pytest.raises(ValueError, match="alpha"):
        safety_envelope(CARTPOLE_BOX, A=A_CARTPOLE, B=B_CARTPOLE, alpha=1.5)
    with pytest.raises(ValueError, match="inscribed"):
        safety_envelope(CARTPOLE_BOX, inscribed="outer")


def test_infeasible_program_carries_the_solver_status():
    # an unstable mode the input cannot reach: no ellipsoid can decrease at rate alpha < 1
    S = SafetySet(torch.eye(2), [-1.0, -1.0], [1.0, 1.0])
    with pytest.raises(EnvelopeError, match="solver status") as info:
        safety_envelope(S, A=[[1.5, 0.0], [0.0, 0.5]], B=[[0.0], [1.0]], alpha=0.9)
    assert info.value.status is not None


def test_a_one_sided_coordinate_counts_as_the_centre_beyond_it():
    envelope = safety_envelope(SafetySet(torch.eye(2), [0.5, -1.0], [2.5, 1.0]))
    plain = envelope.energy(torch.tensor([[3.0, 0.5], [1.0, 0.5]]))
    envelope.one_sided = torch.tensor([True, False])
    sided = envelope.energy(torch.tensor([[3.0, 0.5], [1.0, 0.5], [40.0, 0.0]]))
    # above the centre (1.5) the first coordinate adds nothing; below it, the closed form
    assert float(sided[0]) == pytest.approx(0.25)
    assert float(sided[1]) == pytest.approx(float(plain[1])) == pytest.approx(0.25 + 0.25)
    assert float(sided[2]) == 0.0 and float(plain[0]) > 1.0


def test_forest_eta_rises_within_the_band_of_the_distance_bound():
    from cogrun.envs import ForestNav

    env = ForestNav(robot="vehicle", max_steps=5, seed=0)
    for band in (0.5, 1.0):
        envelope = env.blending_envelope(band)
        d = torch.tensor([0.55, 0.55 + band / 2, 0.55 + band, 4.0, 8.0])
        y = torch.zeros(5, 4)
        y[:, 0] = d
        want = ((0.55 + band - d).clamp(min=0) / band) ** 2
        assert torch.allclose(envelope.eta(y), want.double(), atol=1e-6)
        y[:, 2] = 0.5  # a pitch rate of half its bound adds 0.25
        assert torch.allclose(envelope.eta(y), (want.double() + 0.25).clamp(max=1.0),
                              atol=1e-6)
    with pytest.raises(ValueError, match="band"):
        env.blending_envelope(0.0)
    env.close()


def test_an_inaccurate_optimum_is_kept_quietly_only_with_its_checks(caplog):
    """The cart-pole's robust program comes back ``optimal_inaccurate`` from Clarabel: the
    envelope is built without a warning, the status is recorded and logged at INFO, and the
    checks that make it an envelope hold on the solution itself."""
    import logging
    import warnings

    from cogrun.envs.cartpole import SafeCartPole
    from cogrun.envs.cartpole.model import ENVELOPE_BOX

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any warning fails the construction
        with caplog.at_level(logging.INFO, logger="cogrun.safety"):
            env = SafeCartPole(max_steps=5)
    envelope = env.envelope
    if envelope.status != "optimal":
        assert envelope.status == "optimal_inaccurate"
        assert any("inaccurately" in r.getMessage() for r in caplog.records) or \
            envelope.info.get("cached")
    pts = sphere_points(envelope.P, envelope.center)
    assert bool(ENVELOPE_BOX.contains(pts).all())
    env.close()
