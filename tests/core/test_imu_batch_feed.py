"""run_stream feeds the IMU readings between frames as one batch: the estimate must be
bit-identical to feeding them one by one."""
from pathlib import Path

import numpy as np

from openvins_py.cli.run_simulation import build_simulation
from openvins_py.runs.streams import frames_after_imu, ns_time, simulation_stream
from openvins_py.runs.run_loop import run_stream
from openvins_py.core.vio_manager import VioManager

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "configs" / "sim_default" / "estimator_config.yaml"
TRAJ = REPO / "data" / "trajectories" / "handheld_walk.txt"


def test_batched_imu_feed_equals_per_reading_feed(tmp_path):
    est, sim = build_simulation(str(CONFIG), str(TRAJ), seed=2, duration=4.0)
    init = sim.get_state(float(ns_time(sim.imu_times[0])))
    summary = run_stream(est, simulation_stream(sim, est.calib_camimu_dt), sim.get_state,
                         (sim.true_calib_dt, sim.true_cameras), str(tmp_path), init_state=init)
    assert summary.error == "" and summary.frames > 30
    batched = summary.extra["vio"]

    vio = VioManager(est)
    vio.initialize_with_gt(init)
    stream = simulation_stream(sim, est.calib_camimu_dt)
    for msg in frames_after_imu(stream, lambda: float(vio.state.calib_dt_CAMtoIMU.value[0])):
        if msg[0] == "imu":
            vio.feed_measurement_imu(msg[1], msg[2], msg[3])
        else:
            vio.feed_measurement_simulation(msg[1], msg[2], msg[3])
    np.testing.assert_array_equal(vio.state.imu.value, batched.state.imu.value)
    np.testing.assert_array_equal(vio.state.Cov, batched.state.Cov)
    for x, y in zip(vio.propagator.imu_data, batched.propagator.imu_data):
        np.testing.assert_array_equal(x, y)
    assert vio.last_imu_time == batched.last_imu_time
