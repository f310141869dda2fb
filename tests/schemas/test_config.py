"""crest.toml validation: SI conversion, and every error naming the file and the field."""

import math

import pytest

from crest.schemas import CrestInputError, load_config

GOOD = """\
contract = 1

[dataset]
kind = "rod-image"
name = "rod-200"

[rod]
length_mm = 200.0
diameter_mm = 1.4
youngs_modulus_gpa = 207.0
shear_modulus_gpa = 79.0

[camera]
mm_per_px = 0.15
base_px = [120.0, 540.0]
base_direction_deg = 0.0

[segment]
hsv_low = [35, 60, 40]
hsv_high = [90, 255, 255]

[estimate]
method = "dirac"
n_loads = 1
fourier_terms = 21
"""


def write(tmp_path, text):
    p = tmp_path / "crest.toml"
    p.write_text(text)
    return p


def test_good_config_in_si(tmp_path):
    cfg = load_config(write(tmp_path, GOOD))
    assert cfg.kind == "rod-image" and cfg.name == "rod-200"
    assert cfg.rod.length == pytest.approx(0.2)
    assert cfg.rod.E == pytest.approx(207e9) and cfg.rod.G == pytest.approx(79e9)
    # the dissertation quotes I = J/2 = 1.89e-13 m^4 for the 1.4 mm rod (section 3.2.1)
    assert cfg.rod.I == pytest.approx(1.89e-13, rel=2e-3)
    rod = cfg.rod.rod()
    assert rod.J == pytest.approx(2 * rod.I) and rod.A == pytest.approx(math.pi * 0.7e-3**2)
    assert cfg.camera.base_px == (120.0, 540.0)
    assert cfg.estimate.method == "dirac" and cfg.estimate.fourier_terms == 21


def test_defaults_and_second_moment(tmp_path):
    text = GOOD.replace("diameter_mm = 1.4", "second_moment_mm4 = 0.188574")
    text = text[: text.index("[segment]")]
    cfg = load_config(write(tmp_path, text))
    assert cfg.rod.diameter == pytest.approx(1.4e-3, rel=1e-5)  # circular section assumed
    assert cfg.segment.hsv_low == (35, 60, 40) and cfg.estimate.n_loads == 1
    assert load_config(write(tmp_path, GOOD.replace('name = "rod-200"\n', ""))).name == tmp_path.name


BAD = [
    ("contract = 1\n", "contract = 3\n", "contract"),
    ("contract = 1\n", "", "contract"),
    ('kind = "rod-image"', 'kind = "rod-photo"', "[dataset] kind"),
    ("length_mm = 200.0", "length_mm = -200.0", "[rod] length_mm"),
    ("length_mm = 200.0", 'length_mm = "200"', "[rod] length_mm"),
    ("length_mm = 200.0", "length_mm = nan", "[rod] length_mm"),
    ("diameter_mm = 1.4", "diameter_mm = 1400.0", "[rod] diameter_mm"),
    ("diameter_mm = 1.4", "", "[rod] diameter_mm"),
    ("shear_modulus_gpa = 79.0", "shear_modulus_gpa = 0", "[rod] shear_modulus_gpa"),
    ("shear_modulus_gpa = 79.0", "shear_modulus_gpa = 79.0\nlenght_mm = 3", "[rod] lenght_mm"),
    ("base_px = [120.0, 540.0]", "base_px = [120.0]", "[camera] base_px"),
    ("mm_per_px = 0.15", "", "[camera] mm_per_px"),
    ("hsv_high = [90, 255, 255]", "hsv_high = [190, 255, 255]", "[segment] hsv_high[0]"),
    ("hsv_low = [35, 60, 40]", "hsv_low = [95, 60, 40]", "[segment] hsv_low[0]"),
    ('method = "dirac"', 'method = "spline"', "[estimate] method"),
    ("n_loads = 1", "n_loads = 0", "[estimate] n_loads"),
    ("fourier_terms = 21", "fourier_terms = 2.5", "[estimate] fourier_terms"),
    ("[camera]", "[camra]", "[camra]"),
]


@pytest.mark.parametrize("old,new,field", BAD, ids=[b[2] + ":" + b[1][:20] for b in BAD])
def test_errors_name_file_and_field(tmp_path, old, new, field):
    assert old in GOOD
    path = write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(CrestInputError) as e:
        load_config(path)
    msg = str(e.value)
    assert "\n" not in msg
    assert msg.startswith(path.as_posix())
    assert field in msg


def test_unreadable_files(tmp_path):
    with pytest.raises(CrestInputError, match="not found"):
        load_config(tmp_path / "nope.toml")
    with pytest.raises(CrestInputError, match="malformed TOML"):
        load_config(write(tmp_path, "contract = \n"))
    with pytest.raises(CrestInputError, match="is a directory"):
        load_config(tmp_path)
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(CrestInputError, match="cannot read"):
        load_config(tmp_path / "bin.toml")


def test_contract_2_reads_a_contract_1_dataset_the_same(tmp_path):
    """Contract 2 only adds keys: a contract-1 config relabelled 2 parses to the same values."""
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    (tmp_path / "a" / "crest.toml").write_text(GOOD)
    (tmp_path / "b" / "crest.toml").write_text(GOOD.replace("contract = 1", "contract = 2"))
    a, b = (load_config(tmp_path / d / "crest.toml") for d in "ab")
    assert (a.rod, a.camera, a.segment, a.estimate) == (b.rod, b.camera, b.segment, b.estimate)


@pytest.mark.parametrize("bad", ['kind = ["rod-image"]', "kind = 3", 'kind = { a = 1 }'])
def test_kind_of_the_wrong_type_is_one_line(tmp_path, bad):
    (tmp_path / "crest.toml").write_text(GOOD.replace('kind = "rod-image"', bad))
    with pytest.raises(CrestInputError, match=r"\[dataset\] kind"):
        load_config(tmp_path / "crest.toml")


@pytest.mark.parametrize("section, line", [("[camera]", 'intrinsics = "cam.yml"'), ("[camera]", 'calibration_images = "v/*.png"'), ("[segment]", 'mode = "grey"')])
def test_contract_2_camera_keys_read_in_contract_2_refused_in_1(tmp_path, section, line):
    text = GOOD.replace(section + "\n", section + "\n" + line + "\n")
    if section == "[segment]" and section not in GOOD:
        text += "\n[segment]\n" + line + "\n"
    (tmp_path / "crest.toml").write_text(text)
    with pytest.raises(CrestInputError, match="contract-2 key: set contract = 2"):
        load_config(tmp_path / "crest.toml")
    (tmp_path / "crest.toml").write_text(text.replace("contract = 1", "contract = 2"))
    load_config(tmp_path / "crest.toml")
