"""One behaviour for every output path (uahl.cli._options.OutPath)."""

import os
from pathlib import Path

import click
import pytest
from click.testing import CliRunner

from uahl.cli import main
from uahl.cli._options import OutPath, output_file
from uahl.data.io import read_recording, write_revsted
from uahl.data.synthetic import synthetic_recording
from uahl.errors import UahlError


def _probe(kind: str) -> click.Command:
    @click.command()
    @click.option("--out", type=OutPath(kind), required=True)
    def cmd(out: Path) -> None:
        click.echo(f"OUT={out}|dir={out.is_dir()}")

    return cmd


def _run(cmd, *args):
    return CliRunner().invoke(cmd, [str(a) for a in args])


@pytest.fixture
def places(tmp_path):
    folder = tmp_path / "folder"
    folder.mkdir()
    file = tmp_path / "file.csv"
    file.write_text("x")
    return {"folder": folder, "file": file, "new": tmp_path / "new", "tmp": tmp_path}


def test_file_kind(places):
    cmd = _probe("file")
    assert "OUT=" in _run(cmd, "--out", places["file"]).output  # replaced later, atomically
    new = _run(cmd, "--out", places["tmp"] / "a" / "b.csv")
    assert new.exit_code == 0 and f"OUT={places['tmp'] / 'a' / 'b.csv'}" in new.output
    for bad in (places["folder"], f"{places['new']}/"):
        result = _run(cmd, "--out", bad)
        assert result.exit_code == 2 and "is a folder; give a file name" in result.output
    blocked = _run(cmd, "--out", places["file"] / "x.csv")
    assert blocked.exit_code == 2 and f"{places['file']} is a file, not a folder" in blocked.output


def test_dir_kind(places):
    cmd = _probe("dir")
    for good in (places["folder"], places["new"], f"{places['new']}/"):
        assert _run(cmd, "--out", good).exit_code == 0
    on_file = _run(cmd, "--out", places["file"])
    assert on_file.exit_code == 2 and "is an existing file; give a folder" in on_file.output
    below_file = _run(cmd, "--out", places["file"] / "sub")
    assert below_file.exit_code == 2 and "cannot create the output folder" in below_file.output


def test_file_or_dir_kind(places):
    cmd = _probe("file_or_dir")
    slash = _run(cmd, "--out", f"{places['new']}/")
    assert slash.exit_code == 0 and "dir=True" in slash.output and places["new"].is_dir()
    assert "dir=True" in _run(cmd, "--out", places["folder"]).output
    assert "dir=False" in _run(cmd, "--out", places["tmp"] / "one.csv").output
    assert "dir=False" in _run(cmd, "--out", places["tmp"] / "one.parquet").output
    no_suffix = _run(cmd, "--out", places["tmp"] / "outputs")
    assert "dir=True" in no_suffix.output and (places["tmp"] / "outputs").is_dir()
    on_file = _run(cmd, "--out", places["file"] / "sub")
    assert on_file.exit_code == 2 and f"{places['file']} is a file" in on_file.output
    assert output_file(places["folder"], "r_vmm.csv", many=True) == places["folder"] / "r_vmm.csv"
    assert output_file(places["file"], "r_vmm.csv", many=False) == places["file"]
    with pytest.raises(UahlError, match="several outputs"):
        output_file(places["file"], "r_vmm.csv", many=True)


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_read_only_place(places):
    ro = places["tmp"] / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        for kind in ("file", "dir", "file_or_dir"):
            result = _run(_probe(kind), "--out", ro / "x.csv")
            assert result.exit_code == 2 and "no permission to write" in result.output
    finally:
        ro.chmod(0o700)


def test_data_convert_follows_the_rules(places):
    src = write_revsted(synthetic_recording(200, seed=4), places["tmp"] / "r.csv")
    runner = CliRunner()
    into_folder = runner.invoke(main, ["data", "convert", str(src), str(places["folder"])])
    assert into_folder.exit_code == 2 and "is a folder" in into_folder.output
    assert list(places["folder"].iterdir()) == []
    over = runner.invoke(main, ["data", "convert", str(src), str(places["file"])])
    assert over.exit_code == 0
    assert len(read_recording(places["file"])) == 200  # the existing file was replaced
    nested = places["tmp"] / "deep" / "er" / "r.parquet"
    assert runner.invoke(main, ["data", "convert", str(src), str(nested)]).exit_code == 0
    assert len(read_recording(nested)) == 200


def test_vmm_out_new_folder_with_slash_holds_the_file(places):
    src = write_revsted(synthetic_recording(300, seed=6), places["tmp"] / "one.csv")
    runner = CliRunner()
    result = runner.invoke(main, ["vmm", str(src), "--out", f"{places['new']}/"])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in places["new"].iterdir()) == ["one_vmm.csv"]
    into_file = runner.invoke(main, ["vmm", str(src), "--out", str(places["tmp"] / "b.csv")])
    assert into_file.exit_code == 0 and (places["tmp"] / "b.csv").is_file()
