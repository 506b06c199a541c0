"""`make demo`'s command, shortened: the record and mission launch files (recorder, mapper, policy server,
explorer as processes), a mission over ROS sent as an explore goal, pictures, a bag."""
from __future__ import annotations

import json
import subprocess

from conftest import MAPS, REPO, ros2_run_path


def test_the_demo_explores_a_real_map_over_ros_and_records_it(tmp_path):
    world = f"map:{MAPS / 'aws_small_house' / 'map.yaml'}"
    result = subprocess.run([ros2_run_path("mav-explore"), "demo", "--steps", "150", "--world", world,
                             "--output", str(tmp_path)], capture_output=True, text=True, timeout=300, cwd=REPO)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["steps"] == 150 and summary["mission"] == "step_budget"
    assert 0.0 < summary["final_coverage"] <= 1.0 and summary["bag_healthy"]
    assert summary["bag_topics"]["/step_result"]["count"] >= 151
    # the explore goal's result says which steps a global plan flew: the trajectory colours them (the shipped model
    # needs the planner on this map: two runs with the 100 k-step model)
    segments = summary["planned_segments"]
    assert segments and all(1 <= first <= last <= 150 and kind in ("frontier", "home")
                            for first, last, kind in segments)
    assert summary["bag_topics"]["/action"]["count"] == 150
    # every process of the launch files, each stopped cleanly once the mission had ended
    assert summary["exit_codes"] == {"recorder_node": 0, "mapper_node": 0, "policy_server_node": 0,
                                     "explore_node": 0}, summary["exit_codes"]
    assert "coverage" in result.stdout.splitlines()[-1] and "dqn + frontier" in result.stdout
    for picture in ("coverage.png", "trajectory.png"):
        assert (tmp_path / picture).read_bytes()[:4] == b"\x89PNG"
