"""The MyoArm subject (hardware/sim/myoarm.py) against facts: the placement rule, its hand on the
handle, its static optimisation checked through MuJoCo's own actuation, its moment arms against
the model's ``actuator_moment``, finite differences of its muscle lengths and published values,
EMG that rises with effort, and the left-arm mirror."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco", reason="the myoarm extra (pip install 'myoseek[myoarm]')")

from hardware.sim.arm import Arm  # noqa: E402
from hardware.sim.myoarm import MyoArmUnavailable, myoarm_model  # noqa: E402
from hardware.sim.protocol import SubjectModel  # noqa: E402
from hardware.sim.subject import SimSubject, load_subject  # noqa: E402

D = math.radians


@pytest.fixture(scope="module")
def subj():
    return load_subject("myoarm")


def _dense_moment(body) -> np.ndarray:
    m, d = body.model, body.data
    out = np.zeros((m.nu, m.nv))
    mujoco.mju_sparse2dense(
        out, d.actuator_moment, d.moment_rownnz, d.moment_rowadr, d.moment_colind
    )
    return out


def test_missing_extra_is_named(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "myo_sim.build.compose", None)
    with pytest.raises(MyoArmUnavailable) as e:
        myoarm_model.__wrapped__()
    assert "myoseek[myoarm]" in str(e.value) and "'myoarm' extra" in str(e.value)


def test_both_subjects_satisfy_the_protocol(subj) -> None:
    assert isinstance(subj, SubjectModel)
    assert isinstance(load_subject("default"), SubjectModel)
    assert isinstance(subj, SimSubject)
    assert subj.muscle_names[:4] == ("DELT2", "DELT1", "BIClong", "PECM1")
    assert len(subj.muscle_names) >= 20 and "BICshort" in subj.muscle_names


def test_placement_rule_at_the_centre(subj) -> None:
    body = subj.arm
    p = body.points_w(body.q_center)
    np.testing.assert_allclose(p["grip"], subj.center_w, atol=1e-5)
    pl = subj.profile.placement
    want = Arm.place_shoulder(
        subj.center_w,
        type("G", (), {"full_reach_m": body.full_reach_m})(),
        pl.reach_fraction,
        pl.shoulder_above_hand_m,
        pl.shoulder_lateral_m,
    )
    np.testing.assert_allclose(p["shoulder"], want, atol=1e-5)
    assert p["shoulder"][2] - p["grip"][2] == pytest.approx(0.15, abs=1e-5)
    assert np.linalg.norm(p["shoulder"] - p["grip"]) == pytest.approx(
        0.75 * body.full_reach_m, abs=1e-5
    )
    assert math.degrees(body.swivel_at(body.q_center)) == pytest.approx(20.0, abs=1e-3)
    # MoBL's arm (gleno-humeral centre to the third metacarpal) is 0.55-0.65 m long.
    assert 0.55 <= body.full_reach_m <= 0.65


def test_the_arm_follows_the_handle(subj) -> None:
    """At every muscle update the model's grip is where the handle is (IK of the actual hand)."""
    c = subj.center_w
    subj.reset(c, 1)
    dt = 0.002
    worst = 0.0
    updates = 0
    q_prev = subj.joint_angles_rad
    for k in range(1, 1001):
        t = k * dt
        ph = 2 * math.pi * t / 2.0
        hand = c + np.array([0.0, 0.15 * math.cos(ph) - 0.15, 0.06 * math.sin(ph)])
        vel = np.array([0.0, -0.15 * math.sin(ph), 0.06 * math.cos(ph)]) * (2 * math.pi / 2.0)
        subj.see(t, np.array([hand[1] - c[1], hand[2] - c[2]]), 0.0)
        subj.step(t, dt, hand, vel)
        q = subj.joint_angles_rad
        if not np.array_equal(q, q_prev):  # a muscle update (125 Hz) solved IK for this hand
            updates += 1
            g = subj.arm.points_w(q)["grip"]
            worst = max(worst, float(np.linalg.norm(g - hand)))
            q_prev = q
    assert subj.ik_failures == 0
    assert updates >= 240
    assert worst < 1e-5
    # The swivel rule holds everywhere, not only at the centre.
    assert math.degrees(subj.arm.swivel_at(subj.joint_angles_rad)) == pytest.approx(20.0, abs=1e-3)


def test_tracking_error_in_the_band_on_the_sim_wam() -> None:
    from backend.rt.runner import HeadlessSession, landscape_detail

    sess = HeadlessSession(subject="myoarm", seed=0, fatigue=False)
    try:
        r = landscape_detail([[1, 5, 3, 5]], [D(30.0)], measure_revolutions=2, session=sess)
        assert 0.015 <= float(r["rms_tracking_error_m"][0]) <= 0.05
        assert sess.subject.infeasible_count == 0 and sess.subject.ik_failures == 0
    finally:
        sess.close()
    assert 0.0 < float(r["J"][0, 0]) < 5e-3


def test_static_optimisation_meets_the_torques_through_mujoco(subj) -> None:
    """a from the SO, fed to MuJoCo's own muscle model as activations, must produce τ."""
    body = subj.arm
    rng = np.random.default_rng(3)
    sel = subj._sel
    for _ in range(8):
        q = body.q_center + rng.uniform(-0.2, 0.2, 4)
        dq = rng.uniform(-0.5, 0.5, 4)
        ddq = rng.uniform(-2.0, 2.0, 4)
        f = rng.uniform(-20.0, 20.0, 3)
        tau = body.joint_torques(q, dq, ddq, f)
        a = subj._solve(q, tau, dq, np.ones(len(sel)))
        assert a.min() >= 0.0 and a.max() <= 1.0
        assert np.abs(subj.last_residual_nm).max() < 1e-3
        d = body.data
        d.act[:] = 0.0
        d.act[sel] = a
        mujoco.mj_fwdActuation(body.model, d)
        np.testing.assert_allclose(body._G.T @ d.qfrc_actuator, tau, atol=2e-3)
    # An impossible torque is flagged, not silently met.
    before = subj.infeasible_count
    subj._solve(body.q_center, np.array([0.0, 500.0, 0.0, 0.0]), None, np.ones(len(sel)))
    assert subj.infeasible_count == before + 1


def test_moment_arms_match_actuator_moment_and_length_derivatives(subj) -> None:
    body = subj.arm
    m, d = body.model, body.data
    names = [m.actuator(i).name for i in range(m.nu)]
    elbow_dof = int(m.jnt_dofadr[m.joint("elbow_flexion_r").id])
    for q in ([D(90), D(30), 0.0, D(90)], [0.0, D(60), D(10), D(45)], list(body.q_center)):
        r = subj.moment_arms(q)
        raw = _dense_moment(body)
        for mus in ("DELT1", "DELT2", "BIClong"):
            # Elbow: uncoupled, so the model's own actuator_moment column, sign flipped.
            assert r[mus][3] == pytest.approx(-raw[names.index(mus), elbow_dof], abs=1e-12)
            # Every coordinate, through the girdle coupling: −∂L/∂q by central differences.
            for k in range(4):
                h = 1e-5
                lens = []
                for s in (1.0, -1.0):
                    qq = np.array(q, dtype=float)
                    qq[k] += s * h
                    d.qpos[:] = body._G @ qq
                    mujoco.mj_fwdPosition(m, d)
                    lens.append(float(d.actuator_length[names.index(mus)]))
                assert r[mus][k] == pytest.approx(-(lens[0] - lens[1]) / (2 * h), abs=2e-5)


def _gh_moment_arm(subj, q, mus: str, joint: str) -> float:
    """Moment arm about one joint alone (the scapula held), as cadaver studies measure it."""
    body = subj.arm
    m = body.model
    subj.moment_arms(q)
    names = [m.actuator(i).name for i in range(m.nu)]
    return -float(_dense_moment(body)[names.index(mus), int(m.jnt_dofadr[m.joint(joint).id])])


def test_moment_arms_against_published_values(subj) -> None:
    # Lateral deltoid, gleno-humeral abduction (elv_angle 0): Kuechle et al. 1997 and Ackland et
    # al. 2008 report ~3 cm at 60-90° abduction and a moment arm that grows with abduction.
    ab = [
        _gh_moment_arm(subj, [0.0, D(e), 0.0, 0.0], "DELT2", "shoulder_elv_r")
        for e in (0.1, 30, 60, 90)
    ]
    assert 0.025 <= ab[3] <= 0.045
    assert ab[0] < ab[1] < ab[2] < ab[3]
    # (At the side MyoArm gives −0.2 cm, below the 1-2 cm published: docs/myoarm.md.)
    # Anterior deltoid, flexion plane (elv_angle 90°): a flexor at 15-60° elevation with 2-6 cm
    # (Kuechle 1997: the anterior deltoid is the largest flexion moment arm of the deltoid).
    fl = [
        _gh_moment_arm(subj, [D(90), D(e), 0.0, 0.0], "DELT1", "shoulder_elv_r")
        for e in (15, 30, 45, 60)
    ]
    assert all(0.02 <= x <= 0.06 for x in fl)
    # Biceps long head at the elbow: Murray et al. 1995, 3.5-5.5 cm at 90° flexion, much less
    # near full extension.
    b90 = subj.moment_arms([0.0, D(0.1), 0.0, D(90)])["BIClong"][3]
    b15 = subj.moment_arms([0.0, D(0.1), 0.0, D(15)])["BIClong"][3]
    assert 0.035 <= b90 <= 0.055
    assert b15 < 0.5 * b90


def test_activations_and_emg_rise_with_effort(subj) -> None:
    body = subj.arm
    q = body.q_center
    n = len(subj.muscle_names)
    # Pushing the handle upward (the hand on the robot, N) needs more shoulder flexors.
    a = [
        subj._solve(
            q,
            body.joint_torques(q, np.zeros(4), np.zeros(4), np.array([0.0, 0.0, fz])),
            None,
            np.ones(n),
        )
        for fz in (0.0, 20.0, 40.0)
    ]
    ch = [subj._mix @ x for x in a]
    assert ch[0][1] < ch[1][1] < ch[2][1]  # anterior deltoid (DELT1)
    # Isometric efforts: every channel's EMG grows with the level asked for.
    from core.constants import MUSCLES

    for c, ch_name in enumerate(MUSCLES):
        rms = []
        for level in (0.2, 0.6, 1.0):
            subj.reset(subj.center_w, 2)
            subj.set_effort_override(ch_name, level)
            x = []
            for k in range(1, 301):
                t = k * 0.002
                subj.see(t, np.zeros(2), 0.0)
                subj.step(t, 0.002, subj.center_w, np.zeros(3))
                e = subj.emg(4)
                if k > 150:
                    x.append(e[:, c])
            rms.append(float(np.sqrt(np.mean(np.concatenate(x) ** 2))))
        assert rms[0] < rms[1] < rms[2], (ch_name, rms)
        assert rms[2] == pytest.approx(1e-3, rel=0.15)  # the electrode gain at full activation
    subj.set_effort_override(None)


def test_left_arm_is_the_mirror_image(subj) -> None:
    left = load_subject("myoarm_left")
    c = subj.center_w
    pr = subj.arm.points_w(subj.arm.q_center)["shoulder"]
    pl = left.arm.points_w(left.arm.q_center)["shoulder"]
    np.testing.assert_allclose(pl, [pr[0], 2 * c[1] - pr[1], pr[2]], atol=1e-9)
    hand_r = c + np.array([0.0, 0.05, 0.03])
    hand_l = c + np.array([0.0, -0.05, 0.03])
    f_r = np.array([1.0, 4.0, 6.0])
    f_l = np.array([1.0, -4.0, 6.0])
    tr = subj.arm.joint_torques(subj.arm.ik(hand_r), np.zeros(4), np.zeros(4), f_r)
    tl = left.arm.joint_torques(left.arm.ik(hand_l), np.zeros(4), np.zeros(4), f_l)
    np.testing.assert_allclose(tl, tr, atol=1e-9)


def test_myoarm_is_a_builtin_subject_and_the_model_field_is_checked() -> None:
    from hardware.sim.profiles import ProfileError, load_profile, profile_from_mapping
    from hardware.sim.subject import list_subjects

    assert {"myoarm", "myoarm_left"} <= set(list_subjects())
    assert load_profile("myoarm").model == "myoarm"
    assert load_profile("default").model == "builtin"
    with pytest.raises(ProfileError, match="model must be one of"):
        profile_from_mapping({"model": "opensim"})


def test_a_trial_through_the_tick_on_the_myoarm_rig() -> None:
    """What `myoseek simulate --subject myoarm` runs: the sim rig, the tick, the EMG chain."""
    from backend.rt.runner import HeadlessSession

    sess = HeadlessSession(subject="myoarm", seed=0, fatigue=False, settle_s=1.0)
    try:
        run = sess.run_trial(
            {
                "weights": [1, 5, 3, 5],
                "max_duration_s": 6.0,
                "stop_on_convergence": False,
                "mode": "fixed",
            },
            record=False,
        )
    finally:
        sess.close()
    res = run.result
    assert 0.015 <= res["rms_tracking_error_m"] <= 0.05
    # J through the real EMG chain: the envelope of ~0.8 mV·W activations, rectified-mean scale.
    assert 2e-4 < res["mean_J"] < 2e-3


def test_a_trial_after_reset_repeats_exactly(subj) -> None:
    runs = []
    for _ in range(2):
        subj.reset(subj.center_w, 5, clear_fatigue=True)
        acts = []
        for k in range(1, 301):
            t = k * 0.002
            ph = math.pi * t
            uv = np.array([0.1 * math.cos(ph) - 0.1, 0.04 * math.sin(ph)])
            subj.see(t, uv, 0.0)
            hand = subj.center_w + uv[0] * subj.u_w + uv[1] * subj.v_w
            subj.step(t, 0.002, hand, np.zeros(3))
            acts.append(subj.muscle_activations)
        runs.append(np.array(acts))
    assert np.array_equal(runs[0], runs[1])


def test_the_documented_passive_delt2_of_the_shipped_model(subj) -> None:
    """docs/myoarm.md rests on this fact of MyoArm as shipped: with the arm hanging, DELT2 is past
    the top of its length range and pulls passively with > 50 % of F0 (565 N of 909 N); at 90°
    abduction it is slack. If a myo-sim release changes it, the comparison must be redone."""
    m = subj.arm.model
    i = m.actuator("DELT2").id
    k = subj.muscle_names.index("DELT2")
    f0 = float(m.actuator_gainprm[i, 2])
    out = {}
    for label, q in (("side", [0.0, D(1), 0.0, 0.0]), ("abd90", [0.0, D(90), 0.0, 0.0])):
        subj.arm.joint_torques(q, np.zeros(4), np.zeros(4), np.zeros(3))
        _, _, passive = subj.arm.muscle_state(subj._sel, False)
        out[label] = -float(passive[k])
        if label == "side":
            assert subj.arm.data.actuator_length[i] > m.actuator_lengthrange[i, 1]
    assert out["side"] > 0.5 * f0
    assert out["abd90"] < 0.02 * f0


def test_building_the_model_leaves_no_mujoco_log(tmp_path, monkeypatch, capfd) -> None:
    monkeypatch.chdir(tmp_path)
    model = myoarm_model.__wrapped__()
    assert model.nu == 63
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    assert "empty prefix" not in capfd.readouterr().err
