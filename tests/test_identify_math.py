"""Identification numerics (control/identification.py, control/excitation.py,
control/joint_reference.py): the regressor against Pinocchio's inverse dynamics, the base
parameters, the excitation's boundary conditions and limits, the fit on synthetic data, the
physically consistent model and its configuration table."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from control.excitation_design import FourierExcitation
from control.identification import (
    N_STANDARD,
    base_parameters,
    fit_samples,
    physical_model,
    standard_parameters,
    standard_regressor,
)
from drivers.config import SeekerConfig
from drivers.errors import ConfigError, TrialError
from drivers.robot import apply_model, load_robot
from drivers.validation import load_config

CFG = SeekerConfig()
ROBOT = load_robot(CFG)
EPS = ROBOT.coulomb_smoothing_rad_s
BASE = base_parameters(ROBOT.model, EPS)
TRUE = load_robot(CFG, mass_scale=1.5, friction_scale=3.0, identified=False)


def _friction(model: pin.Model, dq: np.ndarray) -> np.ndarray:
    return np.asarray(model.damping) * dq + np.asarray(model.friction) * np.tanh(dq / EPS)


def test_regressor_times_parameters_is_pinocchios_inverse_dynamics_plus_friction() -> None:
    rng = np.random.default_rng(7)
    q, dq, ddq = rng.standard_normal((3, 20, 2))
    for robot in (ROBOT, TRUE):
        m = robot.model
        w = standard_regressor(m, q, dq, ddq, EPS)
        assert w.shape == (40, N_STANDARD)
        tau = (w @ standard_parameters(m)).reshape(-1, 2)
        data = m.createData()
        for k in range(20):
            # pin.rnea includes the rotor inertia (model.armature) on the joint accelerations
            ref = pin.rnea(m, data, q[k], dq[k], ddq[k]) + _friction(m, dq[k])
            np.testing.assert_allclose(tau[k], ref, atol=1e-12)


def test_base_parameters_reproduce_every_torque_of_the_planar_arm() -> None:
    # no gravity in the horizontal plane: 5 rigid-body combinations and 4 friction terms
    assert BASE.count == 9
    assert sum("coulomb" in n or "viscous" in n for n in BASE.names) == 4
    rng = np.random.default_rng(11)  # states the QR never saw
    q, dq, ddq = rng.standard_normal((3, 50, 2)) * 2.0
    w = standard_regressor(TRUE.model, q, dq, ddq, EPS)
    theta = standard_parameters(TRUE.model)
    np.testing.assert_allclose(BASE.regressor(w) @ BASE.of(theta), w @ theta, atol=1e-10)
    # and the base regressor has full rank
    assert np.linalg.matrix_rank(BASE.regressor(w)) == BASE.count


def test_the_fourier_excitation_starts_and_ends_each_period_at_rest_at_q0() -> None:
    rng = np.random.default_rng(3)
    omegas = 2 * math.pi * 0.2 * np.arange(1, 5)
    a = rng.standard_normal((2, 4))
    a -= a.mean(axis=1, keepdims=True)  # Σ a = 0
    b = rng.standard_normal((2, 4))
    b -= np.outer(b @ omegas / (omegas @ omegas), omegas)  # Σ ω b = 0
    exc = FourierExcitation((0.4, 1.1), 0.2, a, b, 2)
    q, dq, ddq = exc.sample(np.array([0.0, 5.0, 10.0]))
    np.testing.assert_allclose(q, [[0.4, 1.1]] * 3, atol=1e-12)
    np.testing.assert_allclose(dq, 0.0, atol=1e-12)
    np.testing.assert_allclose(ddq, 0.0, atol=1e-12)
    # speeds and accelerations are the derivatives of the positions
    t = np.linspace(0.3, 4.7, 50)
    h = 1e-6
    qp, _, _ = exc.sample(t + h)
    qm, _, _ = exc.sample(t - h)
    _, dq_t, _ = exc.sample(t)
    np.testing.assert_allclose((qp - qm) / (2 * h), dq_t, atol=1e-6)


def _synthetic(exc: FourierExcitation, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Encoder positions (20-bit) and the torques the true arm needs, every period."""
    t = np.arange(0.0, exc.duration_s, period_s)
    q, dq, ddq = exc.sample(t)
    m = TRUE.model
    data = m.createData()
    tau = np.array(
        [pin.rnea(m, data, q[k], dq[k], ddq[k]) + _friction(m, dq[k]) for k in range(len(t))]
    )
    step = 2 * math.pi / 2**20
    return np.round(q / step) * step, tau


def test_plan_and_fit_recover_the_true_base_parameters_from_synthetic_data() -> None:
    from control.excitation import plan_identification

    plan = plan_identification(CFG, ROBOT)
    # inside every limit with the margins, well conditioned
    assert plan.check.worst()[0] <= 1.0
    assert plan.design.condition <= CFG.identify.max_condition
    lo, hi = plan.limits.position_bounds()[1]
    assert lo <= plan.check.q_range_rad[1][0] and plan.check.q_range_rad[1][1] <= hi
    q, tau = _synthetic(plan.design.excitation, 1e-3)
    fit = fit_samples(
        ROBOT.model,
        BASE,
        q,
        tau,
        1e-3,
        EPS,
        cutoff_hz=CFG.identify.filter_cutoff_hz,
        trim_s=CFG.identify.trim_s,
        min_speed_rad_s=CFG.identify.min_speed_rad_s,
        delay_periods=(0.0, 0.0),
    )
    true = BASE.of(standard_parameters(TRUE.model))
    scale = np.maximum(np.abs(true), 0.05 * np.abs(true).max())
    np.testing.assert_array_less(np.abs(fit.beta - true) / scale, 0.01)
    assert fit.condition < 50
    assert max(fit.residual_rms_nm) < 0.01
    assert np.all(fit.stderr > 0)


def test_narrow_joint_limits_refuse_the_excitation_in_one_line() -> None:
    from control.excitation import plan_identification

    q0 = ROBOT.ik(*CFG.path.start_m, CFG.arm.elbow_sign)
    narrow = ((q0[0] - 0.15, q0[0] + 0.15), (q0[1] - 0.15, q0[1] + 0.15))
    cfg = dataclasses.replace(CFG, arm=dataclasses.replace(CFG.arm, joint_limits_rad=narrow))
    with pytest.raises(TrialError) as err:
        plan_identification(cfg, load_robot(cfg))
    text = str(err.value)
    assert "\n" not in text and "joint limits" in text
    # a start pose inside the margin leaves no room at all
    tight = ((q0[0] - 0.05, q0[0] + 0.5), narrow[1])
    cfg = dataclasses.replace(CFG, arm=dataclasses.replace(CFG.arm, joint_limits_rad=tight))
    with pytest.raises(TrialError, match="shoulder joint limits at once"):
        plan_identification(cfg, load_robot(cfg))


def _table(beta: np.ndarray) -> str:
    from tools.trial.identify import model_table

    phys = physical_model(ROBOT.model, BASE, beta)

    class _Plan:
        base = BASE

    class _Fit:
        samples, rows_fitted, condition, residual_rms_nm = 1, 2, 1.0, (0.0, 0.0)
        stderr = np.zeros(BASE.count)

    _Fit.beta = beta  # type: ignore[attr-defined]
    return model_table(_Plan(), _Fit(), phys)  # type: ignore[arg-type]


def test_the_physical_model_reproduces_the_base_parameters_and_loads_as_a_config(
    tmp_path: Path,
) -> None:
    true = BASE.of(standard_parameters(TRUE.model))
    path = tmp_path / "identified.toml"
    path.write_text(_table(true), encoding="utf-8")
    cfg = load_config(path)  # validated by the schema
    assert cfg.model.links is not None and cfg.model.links[1].mass_kg > 0
    controller = load_robot(cfg)
    np.testing.assert_allclose(BASE.of(standard_parameters(controller.model)), true, rtol=1e-9)
    # its dynamics equal the true arm's (horizontal plane: base parameters are all that shows)
    rng = np.random.default_rng(5)
    q, dq, ddq = rng.standard_normal((3, 10, 2))
    w = standard_regressor(ROBOT.model, q, dq, ddq, EPS)
    np.testing.assert_allclose(
        w @ standard_parameters(controller.model), w @ standard_parameters(TRUE.model), atol=1e-9
    )
    # the simulator's truth ignores [model]
    assert load_robot(cfg, identified=False).model.inertias[2].mass == ROBOT.model.inertias[2].mass


def test_an_unphysical_model_table_is_refused_naming_the_key(tmp_path: Path) -> None:
    text = _table(BASE.of(standard_parameters(ROBOT.model)))
    lines = text.splitlines()
    i = max(k for k, line in enumerate(lines) if line.startswith("inertia_kgm2"))
    lines[i] = "inertia_kgm2 = [0.001, 0.001, 0.5, 0.0, 0.0, 0.0]"  # izz > ixx + iyy
    bad = tmp_path / "bad.toml"
    bad.write_text("\n".join(lines), encoding="utf-8")
    with pytest.raises(ConfigError, match=r"model\.links\[1\]\.inertia_kgm2"):
        load_config(bad)
    lines[i] = "inertia_kgm2 = [0.01, 0.01, -0.01, 0.0, 0.0, 0.0]"
    bad.write_text("\n".join(lines), encoding="utf-8")
    with pytest.raises(ConfigError, match="positive-definite"):
        load_config(bad)


def test_a_negative_identified_mass_is_not_made_into_a_model() -> None:
    beta = BASE.of(standard_parameters(ROBOT.model)).copy()
    beta[BASE.names.index("link2.mx")] *= -1.0  # fine: the COM may lie either way
    physical_model(ROBOT.model, BASE, beta)
    beta[BASE.names.index("link2.izz")] = -0.01
    with pytest.raises(TrialError, match="not physical"):
        physical_model(ROBOT.model, BASE, beta)


def test_the_joint_reference_is_the_tool_motion_of_the_joint_trajectory() -> None:
    from control.joint_reference import task_space_table

    rng = np.random.default_rng(2)
    a = rng.standard_normal((2, 3))
    a -= a.mean(axis=1, keepdims=True)
    omegas = 2 * math.pi * 0.5 * np.arange(1, 4)
    b = rng.standard_normal((2, 3))
    b -= np.outer(b @ omegas / (omegas @ omegas), omegas)
    exc = FourierExcitation((1.8, 0.9), 0.5, 0.3 * a, 0.3 * b, 1)
    h = 1e-3
    t = np.arange(0.0, 2.0, h)
    q, dq, ddq = exc.sample(t)
    x, v, acc = task_space_table(ROBOT.model, ROBOT.tool_frame_id, q, dq, ddq)
    np.testing.assert_allclose(x, [ROBOT.tool_position(qk) for qk in q], atol=1e-12)
    np.testing.assert_allclose(np.gradient(x, h, axis=0)[2:-2], v[2:-2], atol=1e-5)
    np.testing.assert_allclose(np.gradient(v, h, axis=0)[2:-2], acc[2:-2], atol=1e-4)


def test_apply_model_leaves_out_keys_unchanged() -> None:
    model = ROBOT.model.copy()
    cfg = dataclasses.replace(CFG, model=dataclasses.replace(CFG.model, coulomb_nm=(0.5, 0.25)))
    apply_model(model, cfg)
    assert list(model.friction) == [0.5, 0.25]
    assert list(model.damping) == list(ROBOT.model.damping)
    assert model.inertias[1].mass == ROBOT.model.inertias[1].mass


def _reference() -> object:
    from control.joint_reference import JointReference, task_space_table
    from planner.path_returns import StraightReturn

    exc = FourierExcitation((1.8, 0.9), 0.5, np.array([[0.3, -0.3]] * 2), np.zeros((2, 2)), 1)
    t = np.arange(0.0, exc.duration_s + 1e-9, 1e-3)
    x, v, a = task_space_table(ROBOT.model, ROBOT.tool_frame_id, *exc.sample(t))
    return JointReference("test", x, v, a, 1e-3, StraightReturn(2.0, 2.0, 200.0)), x, v


def test_the_joint_reference_interpolates_holds_at_its_end_and_brakes_to_rest() -> None:
    from control.reference import Phase

    ref, x, v = _reference()  # type: ignore[misc]
    assert ref.step(0.5005) is Phase.SEARCH
    np.testing.assert_allclose(ref.x_m, 0.5 * (x[500] + x[501]), atol=1e-12)
    np.testing.assert_allclose(ref.v_mps, 0.5 * (v[500] + v[501]), atol=1e-12)
    assert not ref.detect(0.1)  # the sensor plays no part
    assert ref.step(5.0) is Phase.HOLD and ref.search_finished
    np.testing.assert_allclose(ref.x_m, x[-1], atol=1e-12)
    ref2, _, _ = _reference()  # type: ignore[misc]
    ref2.step(0.5)
    assert float(np.hypot(*ref2.v_mps)) > 0.01
    ref2.brake(2.0, 200.0)
    phase = Phase.BRAKE
    for _ in range(5000):
        phase = ref2.step(0.0)
        if phase is Phase.HOLD:
            break
    assert phase is Phase.HOLD and not ref2.search_finished
    assert float(np.hypot(*ref2.v_mps)) == 0.0


def test_the_sample_sink_keeps_excitation_cycles_only_and_counts_overflow() -> None:
    from control.telemetry import CycleRecord
    from tools.trial.identify import SampleSink

    sink = SampleSink(2)
    rec = CycleRecord(0, 0.1, 0.2, 0, 0, 1.5, -0.5, 1.4, -0.4, 0, 0, 0, 0, 0, 0, 0, 0, 0, "search")
    sink.cycle(rec._replace(phase="settle"))
    sink.cycle(rec)
    sink.cycle(rec._replace(q1_rad=0.3))
    sink.cycle(rec)
    assert sink.count == 2 and sink.dropped == 1
    np.testing.assert_array_equal(sink.q_rad[:, 0], [0.1, 0.3])
    np.testing.assert_array_equal(sink.tau_cmd_nm[0], [1.5, -0.5])


def test_despike_replaces_repeated_and_spiked_samples_and_keeps_measurements() -> None:
    from control.identification import despike

    step = 2 * math.pi / 2**20
    t = np.arange(0.0, 2.0, 1e-3)
    true = np.column_stack([0.8 * np.sin(2 * math.pi * 0.5 * t), 0.3 * np.cos(2 * math.pi * t)])
    q = np.round(true / step) * step  # a 20-bit encoder
    clean, n = despike(q)
    assert n == 0 and np.array_equal(clean, q)  # measurements are left alone
    bad = q.copy()
    bad[700, 0] = bad[699, 0]  # a late TPDO: the previous sample recorded again
    bad[1200, 1] += 4e-4  # a spike
    fixed, n = despike(bad)
    assert 2 <= n <= 10  # each with its neighbours
    assert abs(fixed[700, 0] - true[700, 0]) < 5 * step
    assert abs(fixed[1200, 1] - true[1200, 1]) < 5 * step
