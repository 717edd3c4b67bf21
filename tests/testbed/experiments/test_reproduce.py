"""`softleg reproduce --quick`: the whole open-loop pipeline in miniature."""

from testbed.cli import main


def test_quick_reproduce_writes_complete_tables_and_detection_helps_offset(tmp_path, capsys):
    out = tmp_path / "report"
    assert main(["reproduce", "--quick", "--out", str(out), "--data", str(tmp_path / "data")]) == 0
    text = (out / "report.md").read_text()
    table2 = text.split("## Table 2")[1].split("## Table 3")[0]
    rows = {
        line.split("|")[1].strip(): line for line in table2.splitlines() if line.startswith("| ") and "---" not in line
    }
    assert set(rows) >= {"normal", "lost", "stretch", "offset", "deviation"}
    for name in ("normal", "lost", "stretch", "offset", "deviation"):
        separate_fd, separate_nofd = rows[name].split("|")[2:4]
        assert "±" in separate_fd and "±" in separate_nofd, rows[name]
    table3 = text.split("## Table 3")[1].split("## Fault detection")[0]
    assert [line.split("|")[1].strip() for line in table3.splitlines() if line.startswith("| ") and "---" not in line][
        1:
    ] == ["0", "50", "90"]
    offset_fd = float(rows["offset"].split("|")[2].split("±")[0])
    offset_nofd = float(rows["offset"].split("|")[3].split("±")[0])
    assert offset_fd < offset_nofd  # fault detection lowers the Offset error
    for fig in ("fig5_scenarios.png", "fig6_consecutive.png", "fig7_sweep.png"):
        assert (out / fig).read_bytes()[:4] == b"\x89PNG"
