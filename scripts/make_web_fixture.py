#!/usr/bin/env python3
"""Build fixtures/flagship_scene.json, the web page's first example: the flagship collision with
scene evidence and a small, quick fit.

Simulates fixtures/flagship.json (55 / 25 mph), takes both rest poses, intermediate poses at a third
and two thirds of each vehicle's time to rest (times discarded) and the E250's longest rear-left
tyre mark (thinned) as evidence, starts the speeds off the truth (50 / 20 mph) and asks for a fit of
both speeds within 200 evaluations, so that the page's fit finishes in seconds. Run from the
repository root after `cargo build --release`.
"""
import json
import subprocess

MPH = 0.44704
base = json.load(open("fixtures/flagship.json"))
result = json.loads(subprocess.run(["target/release/crashfit", "simulate", "fixtures/flagship.json"],
                                   check=True, capture_output=True, text=True).stdout)


def point(p):
    return [round(c, 3) for c in p]


evidence = {"rest": [], "intermediate": [], "tire_marks": []}
for v in result["vehicles"]:
    evidence["rest"].append({"vehicle": v["vehicle"], "position_m": point(v["rest"]["position_m"]),
                             "heading_deg": round(v["rest"]["heading_deg"], 2)})
    t_rest = v["rest"]["time_s"]
    for share in (1 / 3, 2 / 3):
        sample = min(v["trajectory"], key=lambda s: abs(s["t_s"] - share * t_rest))
        evidence["intermediate"].append({"vehicle": v["vehicle"], "position_m": point(sample["position_m"]),
                                         "heading_deg": round(sample["heading_deg"], 2)})
e250 = next(v for v in result["vehicles"] if v["vehicle"] == "e250")
marks = [m for m in e250["tire_marks"] if m["wheel"] == "rear_left"]
mark = max(marks, key=lambda m: len(m["points_m"]))["points_m"]
step = max(1, len(mark) // 12)
thinned = mark[::step] + ([mark[-1]] if (len(mark) - 1) % step else [])
evidence["tire_marks"].append({"vehicle": "e250", "wheel": "rear_left", "points_m": [point(p) for p in thinned]})

case = dict(base)
case["name"] = "Flagship scene: Expedition into E250 with rest poses, intermediate poses and a tyre mark (truth 55 / 25 mph)"
case["motion"][0]["at_impact"]["speed_mps"] = round(50 * MPH, 3)
case["motion"][1]["at_impact"]["speed_mps"] = round(20 * MPH, 3)
case["evidence"] = evidence
case["fit"] = {
    "vary": [
        {"param": "speed_mps", "vehicle": "expedition", "min": round(35 * MPH, 3), "max": round(70 * MPH, 3)},
        {"param": "speed_mps", "vehicle": "e250", "min": round(10 * MPH, 3), "max": round(40 * MPH, 3)},
    ],
    "seed": 7,
    "time_limit_s": 30,
    "max_evaluations": 200,
}
with open("fixtures/flagship_scene.json", "w") as f:
    f.write(json.dumps(case, indent=2) + "\n")
