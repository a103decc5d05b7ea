#!/usr/bin/env python3
"""Build the paper's optimizer experiment (physics.md §10.2 protocol) from crashfit's own simulation.

Simulates fixtures/flagship_tuned.json (the baseline, with the E250's 360° steering ramp), takes both
rest poses and three E250 intermediate poses at 25, 50 and 75 % of its time to rest as evidence (times
discarded), and writes three fit cases that differ only in the E250 steering:
  fit_paper_steering_free.json   steering amplitude and rise time free (fit c)
  fit_paper_no_steering.json     steering held at zero (fit a)
  fit_paper_half_steering.json   steering held at -180° over 0.25 s (fit b)
Each fit varies both speeds (from 20-80 and 5-50 mph), restitution, impulse ratio, the impulse-point
offset and the normal. Run from the repository root after `cargo build --release`.
"""
import copy
import json
import subprocess

MPH = 0.44704
base = json.load(open("fixtures/flagship_tuned.json"))
result = json.loads(subprocess.run(["target/release/crashfit", "simulate", "fixtures/flagship_tuned.json"],
                                   check=True, capture_output=True, text=True).stdout)
by_id = {v["vehicle"]: v for v in result["vehicles"]}
evidence = {"rest": [], "intermediate": []}
for vid, v in by_id.items():
    evidence["rest"].append({"vehicle": vid, "position_m": [round(c, 3) for c in v["rest"]["position_m"]],
                             "heading_deg": round(v["rest"]["heading_deg"], 2)})
e250 = by_id["e250"]
t_rest = e250["rest"]["time_s"]
for share in (0.25, 0.5, 0.75):
    sample = min(e250["trajectory"], key=lambda s: abs(s["t_s"] - share * t_rest))
    evidence["intermediate"].append({"vehicle": "e250", "position_m": [round(c, 3) for c in sample["position_m"]],
                                     "heading_deg": round(sample["heading_deg"], 2)})

vary = [
    {"param": "speed_mps", "vehicle": "expedition", "min": round(20 * MPH, 3), "max": round(80 * MPH, 3)},
    {"param": "speed_mps", "vehicle": "e250", "min": round(5 * MPH, 3), "max": round(50 * MPH, 3)},
    {"param": "restitution", "min": 0.0, "max": 0.5},
    {"param": "impulse_ratio", "min": 0.1, "max": 1.2},
    {"param": "collision_point_offset_m", "min": -0.5, "max": 0.5},
    {"param": "normal_deg", "min": base["collision"]["normal_deg"] - 15, "max": base["collision"]["normal_deg"] + 15},
]


def write(name, title, steering, extra_vary):
    case = copy.deepcopy(base)
    case["name"] = title
    case["motion"][1]["after_impact"]["steering_wheel_deg"] = steering
    # Start the speeds far from the truth (55/25 mph): the fit must find them.
    case["motion"][0]["at_impact"]["speed_mps"] = round(40 * MPH, 3)
    case["motion"][1]["at_impact"]["speed_mps"] = round(15 * MPH, 3)
    case["evidence"] = evidence
    case["fit"] = {"vary": vary + extra_vary, "seed": 7, "time_limit_s": 300}
    with open("fixtures/" + name, "w") as f:
        f.write(json.dumps(case, indent=2) + "\n")


write("fit_paper_steering_free.json", "Paper's fit experiment, E250 steering amplitude and rise time free",
      [[0.0, 0.0], [0.25, -90.0]],
      [{"param": "steering_wheel_deg", "vehicle": "e250", "min": -540.0, "max": 0.0},
       {"param": "steering_rise_s", "vehicle": "e250", "min": 0.05, "max": 0.5}])
write("fit_paper_no_steering.json", "Paper's fit experiment, E250 steering held at zero", [], [])
write("fit_paper_half_steering.json", "Paper's fit experiment, E250 steering held at -180 deg over 0.25 s",
      [[0.0, 0.0], [0.25, -180.0]], [])
