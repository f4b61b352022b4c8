"""``shipatt import``: recorded IMU/master CSV files -> inbound candump log."""
import math

import numpy as np
import pytest

from drivers.candump import read_log
from firmware_py.codec import Codec
from firmware_py.frames import ImuSample, MasterNav, MasterPosition
from tools.sim.importer import ImportFormatError, main, read_imu_csv, read_master_csv
from tools.sim.simulation import simulate
from tools.sim.scenarios import get_scenario

DEG = math.pi / 180.0


@pytest.fixture(scope="module")
def run():
    return simulate(get_scenario("paper-vehicle-1").with_overrides(duration=3.0), 8)


def _write_imu(path, run, increments=False):
    t = run.imu_t_us * 1e-6
    dt = 1.0 / run.scenario.imu_rate_hz
    if increments:
        cols = "t,dthx,dthy,dthz,dvx,dvy,dvz"
        data = np.column_stack([t, run.imu_gyro * dt, run.imu_accel * dt])
    else:
        cols = "t,gx,gy,gz,ax,ay,az"
        data = np.column_stack([t, run.imu_gyro, run.imu_accel])
    np.savetxt(path, data, delimiter=",", header=cols, comments="", fmt="%.12g")


def _write_master(path, run, rates=True):
    t = run.master_t_us * 1e-6
    att = np.degrees(run.master_att)
    lla = run.truth.model.evaluate(t).bow_lla
    cols = ["t", "roll", "pitch", "heading", "ve", "vn", "vu", "lat", "lon", "h"]
    data = [t, att[:, 0], att[:, 1], att[:, 2], *run.master_vel.T, np.degrees(lla[:, 0]),
            np.degrees(lla[:, 1]), lla[:, 2]]
    if rates:
        cols += ["wx", "wy", "wz"]
        data += list(run.master_rate.T)
    np.savetxt(path, np.column_stack(data), delimiter=",", header=",".join(cols), comments="",
               fmt="%.12g")


def _decode(path):
    codec = Codec.from_file()
    out = []
    for f in read_log(path):
        r = codec.decode(f.can_id, f.data)
        if isinstance(r, (ImuSample, MasterNav, MasterPosition)):
            out.append((f.t_us, r))
    return out


@pytest.mark.parametrize("increments", [False, True])
def test_import_round_trip(tmp_path, run, increments):
    _write_imu(tmp_path / "imu.csv", run, increments)
    _write_master(tmp_path / "master.csv", run)
    assert main([str(tmp_path / "imu.csv"), str(tmp_path / "master.csv"), "-o",
                 str(tmp_path / "bus.log"), "--master-latency-us", "8000"]) == 0
    got = _decode(tmp_path / "bus.log")
    t = [a for a, _ in got]
    assert t == sorted(t)
    imu = [(a, s) for a, s in got if isinstance(s, ImuSample)]
    nav = [(a, s) for a, s in got if isinstance(s, MasterNav)]
    pos = [s for _, s in got if isinstance(s, MasterPosition)]
    assert [s.tov_us for _, s in imu] == run.imu_t_us.tolist()
    g = np.array([s.gyro for _, s in imu])
    assert np.max(np.abs(g - run.imu_gyro)) <= 0.5 * 0.005 * DEG + 1e-9
    assert all(a - s.tov_us >= 8000 for a, s in nav)
    assert np.max(np.abs(np.array([s.heading for _, s in nav]) - run.master_att[:, 2])) < 1e-5
    assert all(s.rate_valid for _, s in nav)
    assert len(pos) == 31     # 10 Hz over 0..3 s


def test_master_without_rates_marks_rate_invalid(tmp_path, run):
    _write_imu(tmp_path / "imu.csv", run)
    _write_master(tmp_path / "master.csv", run, rates=False)
    assert main([str(tmp_path / "imu.csv"), str(tmp_path / "master.csv"), "-o",
                 str(tmp_path / "bus.log")]) == 0
    nav = [s for _, s in _decode(tmp_path / "bus.log") if isinstance(s, MasterNav)]
    assert nav and not any(s.rate_valid for s in nav)


def test_master_sigmas_from_the_columns_or_the_options(tmp_path, run):
    """MASTER_ATT and MASTER_HEADING carry the master's reported sigma: per row from
    rp_sigma,heading_sigma, else the options (the firmware counts it in the stern's own sigma,
    consistency.master_error_variance)."""
    _write_imu(tmp_path / "imu.csv", run)
    _write_master(tmp_path / "master.csv", run)
    assert main([str(tmp_path / "imu.csv"), str(tmp_path / "master.csv"), "-o", str(tmp_path / "a.log")]) == 0
    nav = [s for _, s in _decode(tmp_path / "a.log") if isinstance(s, MasterNav)]
    assert {round(math.degrees(s.roll_pitch_sigma), 4) for s in nav} == {0.01}
    assert {round(math.degrees(s.heading_sigma), 4) for s in nav} == {0.03}
    assert main([str(tmp_path / "imu.csv"), str(tmp_path / "master.csv"), "-o", str(tmp_path / "b.log"),
                 "--master-rp-sigma-deg", "0.02", "--master-heading-sigma-deg", "0.1"]) == 0
    nav = [s for _, s in _decode(tmp_path / "b.log") if isinstance(s, MasterNav)]
    assert {round(math.degrees(s.roll_pitch_sigma), 4) for s in nav} == {0.02}
    assert {round(math.degrees(s.heading_sigma), 4) for s in nav} == {0.1}
    text = (tmp_path / "master.csv").read_text().splitlines()
    rows = [text[0] + ",rp_sigma,heading_sigma"] + [r + f",0.05,{0.1 + 0.001 * (i % 2):.3f}"
                                                    for i, r in enumerate(text[1:])]
    (tmp_path / "m2.csv").write_text("\n".join(rows) + "\n")
    assert main([str(tmp_path / "imu.csv"), str(tmp_path / "m2.csv"), "-o", str(tmp_path / "c.log"),
                 "--master-heading-sigma-deg", "0.2"]) == 0     # the columns win over the option
    nav = [s for _, s in _decode(tmp_path / "c.log") if isinstance(s, MasterNav)]
    assert {round(math.degrees(s.roll_pitch_sigma), 4) for s in nav} == {0.05}
    assert [round(math.degrees(s.heading_sigma), 4) for s in nav[:4]] == [0.1, 0.101, 0.1, 0.101]


def test_bad_master_sigmas_are_refused(tmp_path, run, capsys):
    hdr = "t,roll,pitch,heading,ve,vn,vu,lat,lon,h"
    ok = "0.0,1,2,3,0,8,0,31,122,5"
    with pytest.raises(ImportFormatError, match="rp_sigma,heading_sigma"):
        read_master_csv(_lines(tmp_path / "m.csv", hdr + ",rp_sigma\n" + ok + ",0.01\n"))
    with pytest.raises(ImportFormatError, match=r"'heading_sigma': 0.3 deg outside 0.001..0.255") as e:
        read_master_csv(_lines(tmp_path / "m.csv", hdr + ",rp_sigma,heading_sigma\n" + ok + ",0.01,0.03\n"
                               + ok.replace("0.0,", "0.1,", 1) + ",0.01,0.3\n"))
    assert e.value.lineno == 3
    _write_imu(tmp_path / "imu.csv", run)
    _write_master(tmp_path / "master.csv", run)
    with pytest.raises(SystemExit) as ex:
        main([str(tmp_path / "imu.csv"), str(tmp_path / "master.csv"), "-o", str(tmp_path / "x.log"),
              "--master-heading-sigma-deg", "0"])
    assert ex.value.code == 2
    assert "--master-heading-sigma-deg must be within 0.001..0.255" in capsys.readouterr().err
    assert not (tmp_path / "x.log").exists()


def _lines(path, text):
    path.write_text(text)
    return path


@pytest.mark.parametrize("text,line,msg", [
    ("t,gx,gy,gz,ax,ay,az\n0.005,0,0,0,0,0,9.8\n0.010,0,0,x,0,0,9.8\n", 3, "'x' is not a number"),
    ("t,gx,gy,gz,ax,ay,az\n0.005,0,0,0,0,0,9.8\n0.005,0,0,0,0,0,9.8\n", 3,
     r"time 0\.005 s does not increase \(previous row 0\.005 s\)"),
    ("t,gx,gy,gz,ax,ay,az\n0.005,0,0,0,0,0,9.8\n0.010,0,0,0,0,9.8\n", 3, "6 fields, header has 7"),
    ("t,gx,gy,gz,ax,ay,az\n0.005,0,0,nan,0,0,9.8\n", 2, "not finite"),
    ("t,gx,gy,gz\n0.005,0,0,0\n", 1, "either gx"),
    ("0.005,0,0,0,0,0,9.8\n", 1, "header row required"),
])
def test_bad_imu_rows_name_the_line(tmp_path, text, line, msg):
    with pytest.raises(ImportFormatError, match=msg) as e:
        read_imu_csv(_lines(tmp_path / "imu.csv", text))
    assert e.value.lineno == line
    assert f"imu.csv:{line}:" in str(e.value)


def test_bad_master_rows_name_the_line(tmp_path):
    hdr = "t,roll,pitch,heading,ve,vn,vu,lat,lon,h\n"
    ok = "0.0,1,2,3,0,8,0,31,122,5\n"
    with pytest.raises(ImportFormatError, match="pitch") as e:
        read_master_csv(_lines(tmp_path / "m.csv", hdr + ok + "0.02,1,95,3,0,8,0,31,122,5\n"))
    assert e.value.lineno == 3
    with pytest.raises(ImportFormatError, match=r"missing column\(s\) \['h'\]"):
        read_master_csv(_lines(tmp_path / "m.csv", "t,roll,pitch,heading,ve,vn,vu,lat,lon\n"))
    with pytest.raises(ImportFormatError, match="wx,wy,wz"):
        read_master_csv(_lines(tmp_path / "m.csv", hdr.strip() + ",wx\n" + ok.strip() + ",0\n"))
    m = read_master_csv(_lines(tmp_path / "m.csv", hdr + "0.0,1,2,-3,0,8,0,31,122,5\n"))
    assert m.att[0, 2] == pytest.approx(357 * DEG)


def test_a_spreadsheet_export_with_a_byte_order_mark_imports_as_without(tmp_path, run):
    """A CSV saved by a spreadsheet starts with a UTF-8 byte-order mark; it is not part of the
    first column's name (before: "missing column(s) ['t']")."""
    _write_imu(tmp_path / "imu.csv", run)
    _write_master(tmp_path / "master.csv", run)
    for name in ("imu.csv", "master.csv"):
        p = tmp_path / name
        (tmp_path / f"bom_{name}").write_bytes(b"\xef\xbb\xbf" + p.read_bytes())
    assert main([str(tmp_path / "imu.csv"), str(tmp_path / "master.csv"), "-o", str(tmp_path / "a.log")]) == 0
    assert main([str(tmp_path / "bom_imu.csv"), str(tmp_path / "bom_master.csv"), "-o", str(tmp_path / "b.log")]) == 0
    assert (tmp_path / "a.log").read_bytes() == (tmp_path / "b.log").read_bytes()


def test_missing_file_is_a_clean_error(tmp_path):
    with pytest.raises(ImportFormatError, match="cannot open"):
        read_imu_csv(tmp_path / "none.csv")
    with pytest.raises(ImportFormatError, match="cannot open"):
        read_master_csv(tmp_path / "none.csv")


def test_cli_reports_errors_with_exit_code(tmp_path, capsys):
    imu = _lines(tmp_path / "imu.csv", "t,gx,gy,gz,ax,ay,az\n0.005,0,0,0,0,0,oops\n")
    m = _lines(tmp_path / "m.csv", "t,roll,pitch,heading,ve,vn,vu,lat,lon,h\n0,0,0,0,0,0,0,0,0,0\n")
    assert main([str(imu), str(m), "-o", str(tmp_path / "o.log")]) == 2
    assert "imu.csv:2: column 'az'" in capsys.readouterr().err
