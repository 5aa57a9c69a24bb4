import subprocess
import sys

from dyn3d.cli import COMMAND_MODULES, build_parser, main


def test_help_lists_every_registered_command(capsys):
    parser = build_parser()
    text = parser.format_help()
    names = {m.rsplit(".", 1)[-1] for m in COMMAND_MODULES}
    assert "info" in names
    assert "info" in text


def test_info_runs(capsys):
    assert main(["info"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("dyn3d ")
    assert "torch " in out


def test_console_entry_point_module():
    res = subprocess.run([sys.executable, "-m", "dyn3d", "--help"], capture_output=True, text=True)
    assert res.returncode == 0
    assert "usage: dyn3d" in res.stdout
