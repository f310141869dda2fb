"""Small hand-made datasets for the engine tests."""

from __future__ import annotations

from pathlib import Path

TENDON_CASES = {"p1", "p2", "p3"}

TENDON_TOML = """\
contract = 1

[dataset]
kind = "tendon-tracker"

[robot]
length_mm = 400.0
backbone_diameter_mm = 1.4
youngs_modulus_gpa = 207.0
shear_modulus_gpa = 79.0
linear_density_kg_per_m = 0.144
gravity_m_per_s2 = [0.0, -9.81, 0.0]
disks_mm = [100.0, 200.0, 300.0, 400.0]

[[robot.tendons]]
name = "t1"
offset_mm = 7.0
angle_deg = 0.0
end_mm = 400.0

[[robot.tendons]]
name = "t2"
offset_mm = 7.0
angle_deg = 180.0
end_mm = 400.0
"""

def tendon_dataset(d: Path) -> Path:
    """A small tendon-tracker dataset: a straight robot (reachable markers), 3 cases."""
    d.mkdir(parents=True)
    (d / "crest.toml").write_text(TENDON_TOML)
    tr, te = ["case,marker,x_mm,y_mm,z_mm"], ["case,tendon,tension_N"]
    for c in sorted(TENDON_CASES):
        tr += [f"{c},{k},0.0,0.0,{s:.1f}" for k, s in enumerate([100, 200, 300, 400], 1)]  # straight: reachable
        te += [f"{c},t1,1.0", f"{c},t2,0.5"]
    (d / "tracker.csv").write_text("\n".join(tr) + "\n")
    (d / "tensions.csv").write_text("\n".join(te) + "\n")
    (d / "cases.csv").write_text("case,role\np1,test\np2,test\np3,test\n")
    return d
