"""`metrics.csv` after a kill: the logger repairs what it appends to, and readers skip what
a kill cut off, so no row is read without its header."""

from __future__ import annotations

from pathlib import Path

import pytest

from marl_ribppo.config import ConfigError
from marl_ribppo.ppo.logging import MetricsLogger
from marl_ribppo.ppo.plots import read_metrics

HEADER = b"step,key,value\r\n"


def test_a_new_file_holds_its_header_before_any_flush(tmp_path: Path) -> None:
    logger = MetricsLogger(tmp_path, tensorboard=False)
    try:
        logger.log(1, "charts/SPS", 2.0)  # buffered: a kill now must still leave the header
        assert (tmp_path / "metrics.csv").read_bytes() == HEADER
    finally:
        logger.close()
    assert (tmp_path / "metrics.csv").read_bytes() == HEADER + b"1,charts/SPS,2\r\n"


@pytest.mark.parametrize(
    ("before", "kept"),
    [
        (b"", HEADER),  # killed before the first flush
        (b"ste", HEADER),  # killed inside the header
        (HEADER, HEADER),
        (HEADER + b"1,a,2\r\n3,charts/episodic_re", HEADER + b"1,a,2\r\n"),  # mid-write
        (b"1,a,2\r\n", HEADER + b"1,a,2\r\n"),  # rows appended to an empty file earlier
        (b"1,a,2\r\n3,b", HEADER + b"1,a,2\r\n"),
        (b"step,key,value\n1,a,2\n", b"step,key,value\n1,a,2\n"),  # another line ending
    ],
    ids=["empty", "partial_header", "header_only", "partial_row", "headerless", "both", "lf"],
)
def test_the_logger_repairs_the_file_it_appends_to(
    tmp_path: Path, before: bytes, kept: bytes
) -> None:
    path = tmp_path / "metrics.csv"
    path.write_bytes(before)
    logger = MetricsLogger(tmp_path, tensorboard=False)
    logger.log(5, "charts/SPS", 7.0)
    logger.close()
    assert path.read_bytes() == kept + b"5,charts/SPS,7\r\n"
    assert not (tmp_path / "metrics.csv.tmp").exists()
    steps, values = read_metrics(tmp_path)["charts/SPS"]
    assert steps.tolist() == [5.0] and values.tolist() == [7.0]


@pytest.mark.parametrize("text", [b"", HEADER, b"ste", HEADER + b"12,charts/SP"])
def test_a_file_without_complete_rows_reads_as_no_metrics(tmp_path: Path, text: bytes) -> None:
    (tmp_path / "metrics.csv").write_bytes(text)
    assert read_metrics(tmp_path) == {}


def test_reading_skips_a_cut_off_last_line_and_reads_headerless_rows(tmp_path: Path) -> None:
    path = tmp_path / "metrics.csv"
    path.write_bytes(HEADER + b"1,a,2\r\n3,a,4\r\n5,a,6")  # the last row is still being written
    assert read_metrics(tmp_path)["a"][1].tolist() == [2.0, 4.0]
    path.write_bytes(b"1,a,2\r\n3,b,4\r\n")  # what the logger used to append to an empty file
    metrics = read_metrics(tmp_path)
    assert metrics["a"][1].tolist() == [2.0] and metrics["b"][0].tolist() == [3.0]


def test_a_malformed_row_is_one_error_naming_its_line(tmp_path: Path) -> None:
    (tmp_path / "metrics.csv").write_bytes(HEADER + b"1,a,2\r\n1,a,2,3,b,4\r\n")
    with pytest.raises(ConfigError, match=r"metrics.csv:3: malformed row"):
        read_metrics(tmp_path)


def test_the_last_logged_step_skips_the_header_and_a_line_cut_off_mid_write(tmp_path):
    from marl_ribppo.ppo.logging import last_logged_step

    path = tmp_path / "metrics.csv"
    assert last_logged_step(path) is None  # no file
    path.write_text("step,key,value\r\n")
    assert last_logged_step(path) is None  # the header alone
    path.write_text("step,key,value\r\n8,charts/SPS,1\r\n16,charts/SPS,2\r\n24,charts/SP")
    assert last_logged_step(path) == 16  # the row a kill cut off does not count
    path.write_text("8,charts/SPS,1\r\nstep?,x,1\r\n")  # no header (an older logger's file)
    assert last_logged_step(path) == 8
