#!/usr/bin/env python3
"""config/foxglove_layout.json, the Foxglove layout of the stack (the app's "Import from file..."
format: panels by id in configById, their arrangement in layout).

`foxglove_layout.py` prints it; `foxglove_layout.py --write` writes the file (test_foxglove
checks it is current). Topics are the root namespace's; under --namespace NS prefix them.

Panels: the 3D view (the robot from /robot_description and /tf, the support triangle and CoM
target markers, the estimated and true odometry), commanded against measured velocity, the CoM
target against the CoM (no node publishes the stability margin live: the report computes it
from a bag), the joints' torques, the diagnostics.
"""
import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from quad_stability.legs import JOINT_NAMES  # noqa: E402

PATH = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "config", "foxglove_layout.json")


def series(value, label, color=None):
    # receive time: the log time, sim time in a bag and with quad-stability-foxglove --use-sim-time
    # (/cmd_vel has no header)
    s = {"value": value, "label": label, "enabled": True, "timestampMethod": "receiveTime"}
    if color:
        s["color"] = color
    return s


def plot(title, paths, y_label):
    return {"title": title, "paths": paths, "showXAxisLabels": True, "showYAxisLabels": True, "showLegend": True,
            "legendDisplay": "floating", "showPlotValuesInLegend": False, "isSynced": True,
            "xAxisVal": "timestamp", "followingViewWidth": 10, "sidebarDimension": 240, "yAxisLabel": y_label}


def three_d():
    return {
        "followTf": "base_link", "followMode": "follow-position",
        "cameraState": {"perspective": True, "distance": 1.6, "phi": 60, "thetaOffset": 135,
                        "target": [0, 0, 0], "targetOffset": [0, 0, 0], "targetOrientation": [0, 0, 0, 1],
                        "fovy": 45, "near": 0.01, "far": 500},
        "scene": {"transforms": {"showLabel": False, "axisScale": 0.5}},
        "transforms": {},
        "topics": {"/plan/support_triangle": {"visible": True},
                   "/odom": {"visible": True, "type": "arrow", "color": "#4e98e2ff"},
                   "/ground_truth/odom": {"visible": True, "type": "arrow", "color": "#f5774dff"}},
        "layers": {
            "grid": {"visible": True, "layerId": "foxglove.Grid", "instanceId": "grid", "label": "Grid",
                     "frameId": "odom", "size": 10, "divisions": 20, "lineWidth": 1, "color": "#248eff",
                     "position": [0, 0, 0], "rotation": [0, 0, 0], "order": 1},
            "robot": {"visible": True, "layerId": "foxglove.Urdf", "instanceId": "robot", "label": "Robot",
                      "sourceType": "topic", "topic": "/robot_description", "url": "", "filePath": "",
                      "parameter": "", "framePrefix": "", "displayMode": "auto", "fallbackColor": "#ffffff",
                      "showAxis": False, "axisScale": 1, "showOutlines": True, "opacity": 1, "order": 2},
        },
        "publish": {"type": "point", "poseTopic": "/move_base_simple/goal", "pointTopic": "/clicked_point",
                    "poseEstimateTopic": "/initialpose", "poseEstimateXDeviation": 0.5,
                    "poseEstimateYDeviation": 0.5, "poseEstimateThetaDeviation": 0.26179939},
        "imageMode": {},
    }


def layout() -> dict:
    velocity = plot("Velocity: commanded (/cmd_vel) vs estimated (/odom) and true", [
        series("/cmd_vel.linear.x", "commanded vx", "#1f77b4"),
        series("/odom.twist.twist.linear.x", "estimated vx", "#ff7f0e"),
        series("/ground_truth/odom.twist.twist.linear.x", "true vx", "#2ca02c"),
        series("/cmd_vel.linear.y", "commanded vy", "#9467bd"),
        series("/odom.twist.twist.linear.y", "estimated vy", "#8c564b"),
        series("/cmd_vel.angular.z", "commanded wz", "#e377c2"),
        series("/odom.twist.twist.angular.z", "estimated wz", "#7f7f7f"),
    ], "m/s, rad/s (base frame)")
    com = plot("CoM target (support triangle marker 1) vs CoM; the margin is not published live", [
        series("/plan/support_triangle.markers[1].pose.position.x", "target x", "#1f77b4"),
        series("/ground_truth/odom.pose.pose.position.x", "true x", "#ff7f0e"),
        series("/plan/support_triangle.markers[1].pose.position.y", "target y", "#2ca02c"),
        series("/ground_truth/odom.pose.pose.position.y", "true y", "#d62728"),
    ], "m (odom)")
    torques = plot("Joint torques (/joint_states effort)", [
        series(f"/joint_states.effort[{k}]", name) for k, name in enumerate(JOINT_NAMES)], "N m")
    panels = {
        "3D!robot": three_d(),
        "Plot!velocity": velocity,
        "Plot!com": com,
        "Plot!torques": torques,
        "DiagnosticSummary!diagnostics": {"topicToRender": "/diagnostics", "minLevel": 0, "pinnedIds": [],
                                          "hardwareIdFilter": "", "sortByLevel": True},
    }
    arrangement = {
        "direction": "row", "splitPercentage": 55, "first": "3D!robot",
        "second": {"direction": "column", "splitPercentage": 50,
                   "first": {"direction": "column", "first": "Plot!velocity", "second": "Plot!com"},
                   "second": {"direction": "column", "splitPercentage": 60,
                              "first": "Plot!torques", "second": "DiagnosticSummary!diagnostics"}},
    }
    return {"configById": panels, "globalVariables": {}, "userNodes": {},
            "playbackConfig": {"speed": 1}, "layout": arrangement}


def text() -> str:
    return json.dumps(layout(), indent=2) + "\n"


if __name__ == "__main__":
    if "--write" in sys.argv[1:]:
        with open(PATH, "w", encoding="utf-8") as f:
            f.write(text())
        print(f"wrote {os.path.normpath(PATH)}")
    else:
        sys.stdout.write(text())
