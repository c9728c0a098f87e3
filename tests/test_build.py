"""pipebot build: out-of-tree gcc and clang builds, regeneration on a design change, cppcheck over firmware/."""
from __future__ import annotations

import shutil
import subprocess

import pytest

import ctools
from pipebot.designer import config
from pipebot import cli
from pipebot.designer.design import make_design
from pipebot.designer.design_file import canonical_json
from pipebot.designer.firmware_build import build_firmware, firmware_dir


def source_tree_state() -> str:
    return subprocess.run(["git", "status", "--porcelain", "--ignored", "firmware", "templates"],
                          cwd=ctools.REPO, capture_output=True, text=True, timeout=30).stdout


@pytest.mark.parametrize("cc", ctools.COMPILERS)
def test_generate_then_build_works_on_the_default_design(cc, tmp_path, capsys):
    if shutil.which(cc) is None:
        pytest.skip(f"{cc} is not installed")
    before = source_tree_state()
    assert cli.main(["design", "-o", str(tmp_path)]) == 0
    assert cli.main(["generate", "--design", str(tmp_path / "design.json"), "-o", str(tmp_path / "generated")]) == 0
    capsys.readouterr()
    assert cli.main(["build", "--design", str(tmp_path / "design.json"), "--cc", cc, "-o", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "changed" not in out  # generate already rendered this design
    host, sil = tmp_path / f"fw-{cc}" / "pipebot-fw", tmp_path / f"fw-{cc}" / "libpipebot_sil.so"
    assert str(host) in out and host.is_file() and sil.is_file()
    assert source_tree_state() == before  # nothing written into the source tree


def test_build_regenerates_when_the_design_changed(tmp_path, capsys):
    first = make_design(config.load(preset="paper"))
    build_firmware(first.doc, tmp_path, "gcc", targets=("sil",))
    second = make_design(config.load(preset="paper").with_rate(2000.0))
    (tmp_path / "design.json").write_text(canonical_json(second.doc))
    assert cli.main(["build", "--design", str(tmp_path / "design.json"), "-o", str(tmp_path)]) == 0
    assert "changed: regenerated" in capsys.readouterr().out
    assert second.hash in (tmp_path / "generated" / "pb_design.h").read_text()


def test_makefile_honours_cflags(paper_design, tmp_path):
    build_firmware(paper_design.doc, tmp_path, "gcc", targets=())  # renders generated/
    cmd = ["make", "-s", "-C", str(firmware_dir()), f"BUILD={tmp_path}", f"GEN={tmp_path / 'generated'}",
           f"OUT={tmp_path / 'x'}", "CFLAGS=-std=c11 -Werror -DPB_NOT_A_FLAG -fno-such-flag", "sil"]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert result.returncode != 0 and "fno-such-flag" in result.stderr


def test_unknown_compiler_is_one_line(tmp_path, capsys):
    assert cli.main(["design", "-o", str(tmp_path)]) == 0
    capsys.readouterr()
    assert cli.main(["build", "--design", str(tmp_path / "design.json"), "--cc", "no-such-cc", "-o", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no-such-cc" in err[0]


def test_cppcheck_reports_nothing_over_the_whole_firmware(paper_design, tmp_path):
    """The firmware, the generated code, and the harness's C built on them (the batch loop, hil/batch/c)."""
    if shutil.which("cppcheck") is None:
        pytest.skip("cppcheck is not installed; apt-get install cppcheck")
    gen = build_firmware(paper_design.doc, tmp_path, "gcc", targets=()).generated
    fw = ctools.REPO / "firmware"
    batch = ctools.REPO / "hil" / "batch" / "c"
    result = subprocess.run(
        ["cppcheck", "--enable=warning,style,performance,portability", "--error-exitcode=1", "--inline-suppr",
         "--quiet", "-D__linux__", f"-I{fw / 'core'}", f"-I{fw / 'codec'}", f"-I{fw / 'app'}", f"-I{gen}",
         f"-I{batch}", str(fw), str(gen), str(batch)],
        capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert result.stderr.strip() == ""


def test_core_and_codec_have_no_floating_point():
    for folder in ("core", "codec", "app"):
        for path in (ctools.REPO / "firmware" / folder).glob("*.[ch]"):
            code = "\n".join(line.split("//")[0] for line in path.read_text().splitlines())
            for word in ("float ", "double ", "float)", "double)"):
                assert word not in code, f"{path.name}: {word!r}"


def test_ctrl_generic_builds_the_generic_step_into_folders_of_its_own(paper_design, tmp_path):
    """Default: the application calls pb_ctrl_step_design_q; CTRL=generic (ctrl="generic") pb_ctrl_step_q."""
    from pipebot.common.errors import UserError
    from pipebot.hil.links.sil_library import load_library

    default = build_firmware(paper_design.doc, tmp_path, "gcc", targets=("sil",))
    generic = build_firmware(paper_design.doc, tmp_path, "gcc", targets=("sil",), ctrl="generic")
    assert default.sil_library.parent.name == "fw-gcc" and generic.sil_library.parent.name == "fw-gcc-generic"
    for art in (default, generic):  # both steps are in every build
        lib = load_library(art.sil_library)
        assert lib.pb_sil_design_hash32() == int(paper_design.hash[:8], 16)
    base = ["make", "-n", "-B", "-C", str(firmware_dir()), f"BUILD={tmp_path}", f"GEN={default.generated}", "sil"]
    plain = subprocess.run(base, capture_output=True, text=True, timeout=60, check=True).stdout
    with_generic = subprocess.run([*base, "CTRL=generic"], capture_output=True, text=True, timeout=60, check=True).stdout
    assert "-DPB_CTRL_GENERIC" not in plain and "-DPB_CTRL_GENERIC" in with_generic
    assert "pb_ctrl_step_design.c" in plain and "pb_ctrl_step_design.c" in with_generic
    bad = subprocess.run([*base, "CTRL=fast"], capture_output=True, text=True, timeout=60)
    assert bad.returncode != 0 and "CTRL=fast: leave it unset" in bad.stderr
    with pytest.raises(UserError, match="control step 'fast': choose one of design, generic"):
        build_firmware(paper_design.doc, tmp_path, "gcc", ctrl="fast")


def test_a_folder_rendered_by_another_generator_is_rendered_again(tmp_path):
    """After an upgrade the design hash is the same but the templates are not: the stale headers are replaced."""
    from pipebot.designer import generator_stamp
    from pipebot.designer.firmware_build import ensure_generated

    doc = make_design(config.load(preset="paper")).doc
    gen, regenerated = ensure_generated(doc, tmp_path)
    assert regenerated and generator_stamp.current(gen)
    fresh = (gen / "pb_messages.h").read_text()
    assert ensure_generated(doc, tmp_path) == (gen, False)  # current: make's timestamps are kept
    # what an older pipebot left: the same design hash, other headers, its own stamp (or none at all)
    for old_stamp in ("0" * 64, None):
        (gen / "pb_messages.h").write_text("/* rendered by an older pipebot */\n")
        if old_stamp is None:
            (gen / generator_stamp.STAMP).unlink()
        else:
            (gen / generator_stamp.STAMP).write_text(old_stamp)
        assert ensure_generated(doc, tmp_path) == (gen, True)
        assert (gen / "pb_messages.h").read_text() == fresh
