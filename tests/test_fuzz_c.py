"""libFuzzer harnesses of every firmware parser (firmware/fuzz), run for a bounded time.

Each harness is built with clang -fsanitize=fuzzer,address,undefined
(-fno-sanitize-recover=all) from the paper preset's generated code into a
tmp folder (firmware/Makefile, ``make fuzz``), then fuzzed from its
committed seeds (firmware/fuzz/corpus/HARNESS) for FUZZ_SECONDS. A crash,
a leak, undefined behaviour, a timeout or a broken harness property fails
the test: the exit status, the output and the files libFuzzer writes are all
checked. The planted-bug tests show that each kind of finding does fail a
run. Outside CI a missing clang or libFuzzer runtime skips, saying which;
in CI (``CI`` set, as .ci/run sets it) it fails.
"""
from __future__ import annotations

import os
import sys

import pytest

import ctools
from pipebot.designer.codegen import generate

sys.path.insert(0, str(ctools.REPO / "firmware" / "fuzz"))
import fuzz_run  # noqa: E402

FUZZ_SECONDS = int(os.environ.get("PIPEBOT_FUZZ_SECONDS", "5"))
"""Per harness in CI (the long campaigns: benchmarks/bench_fuzz.py, 10^7 runs each); PIPEBOT_FUZZ_SECONDS overrides."""


def _need_libfuzzer() -> None:
    why = fuzz_run.libfuzzer_missing()
    if why is None:
        return
    if ctools.in_ci():
        pytest.fail(f"CI is set, so the fuzz harnesses must build: {why}", pytrace=False)
    pytest.skip(why)


@pytest.fixture(scope="module")
def generated(tmp_path_factory, paper_design):
    _need_libfuzzer()
    gen = tmp_path_factory.mktemp("fuzz-gen") / "generated"
    generate(paper_design.doc, gen)
    return gen


@pytest.fixture(scope="module")
def harnesses(generated, tmp_path_factory):
    return fuzz_run.build(generated, tmp_path_factory.mktemp("fuzz-build"))


def test_every_harness_has_seeds_and_the_makefile_lists_them_all():
    import subprocess

    names = subprocess.run(["make", "-s", "-C", str(fuzz_run.FIRMWARE), "fuzz-harnesses"], capture_output=True,
                           text=True, timeout=60, check=True).stdout.split()
    assert tuple(names) == fuzz_run.HARNESSES
    for h in names:
        seeds = list((fuzz_run.CORPUS / h).iterdir())
        assert seeds and all(0 < p.stat().st_size <= 4096 for p in seeds), h
        assert (fuzz_run.FUZZ_DIR / f"fuzz_{h}.c").is_file()


def test_the_committed_seeds_are_what_fuzz_corpus_writes(tmp_path):
    """tests/fuzz_corpus.py remakes every harness's seeds from the paper design: byte for byte the committed ones."""
    import fuzz_corpus

    assert fuzz_corpus.CORPUS == fuzz_run.CORPUS
    assert fuzz_corpus.main(["-o", str(tmp_path)]) == 0
    written = {p.relative_to(tmp_path): p.read_bytes() for p in sorted(tmp_path.rglob("*")) if p.is_file()}
    committed = {p.relative_to(fuzz_run.CORPUS): p.read_bytes() for p in sorted(fuzz_run.CORPUS.rglob("*"))
                 if p.is_file()}
    assert set(written) == set(committed)
    assert [name for name in written if written[name] != committed[name]] == []


@pytest.mark.parametrize("harness", fuzz_run.HARNESSES)
def test_harness_runs_clean_for_a_bounded_time(harness, harnesses, tmp_path):
    r = fuzz_run.run(harnesses[harness], tmp_path, fuzz_run.CORPUS / harness, seconds=FUZZ_SECONDS)
    assert r.clean, (f"exit {r.returncode}; findings {r.findings}; files {[p.name for p in r.artifacts]}\n"
                     f"{r.output[-6000:]}")
    # It really fuzzed: the final figures were printed, and not from a handful of inputs.
    assert r.executions is not None and r.executions > 1000, r.output[-3000:]
    assert r.cov is not None and r.cov > 0 and r.ft is not None, r.output[-3000:]
    # The committed seeds were not written to (new inputs go to tmp_path/corpus).
    assert all(p.stat().st_size <= 4096 for p in (fuzz_run.CORPUS / harness).iterdir())


PLANTED = {
    1: ("AddressSanitizer: heap-buffer-overflow", "crash-"),
    2: ("runtime error: signed integer overflow", "crash-"),
    3: ("LeakSanitizer: detected memory leaks", "leak-"),
}


@pytest.mark.parametrize("plant", sorted(PLANTED), ids=["out_of_bounds", "signed_overflow", "leak"])
def test_a_planted_bug_fails_the_run(plant, generated, tmp_path):
    """The same harness and run as above with one bug planted (pb_fuzz.h PB_FUZZ_PLANT): the run must fail."""
    exe = fuzz_run.build(generated, tmp_path / "build", defs=(f"-DPB_FUZZ_PLANT={plant}",),
                         harnesses=("deframer",))["deframer"]
    r = fuzz_run.run(exe, tmp_path, fuzz_run.CORPUS / "deframer", seconds=FUZZ_SECONDS)
    report, prefix = PLANTED[plant]
    assert not r.clean
    assert r.returncode != 0, r.output[-3000:]
    assert report in r.output, r.output[-3000:]
    assert any(p.name.startswith(prefix) for p in r.artifacts), [p.name for p in r.artifacts]
    # The input it wrote reproduces the finding on its own.
    again = fuzz_run.run(exe, tmp_path / "replay", None,
                         inputs=(next(p for p in r.artifacts if p.name.startswith(prefix)),))
    assert again.returncode != 0 and report in again.output, again.output[-3000:]
