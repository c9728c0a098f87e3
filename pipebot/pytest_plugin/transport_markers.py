"""Which transports a test runs over: ``--pipebot-transport`` and the two markers.

Every test whose fixtures include ``pipebot_transport`` (all that use ``pipebot_hil``) is parametrized over
the requested transports, one test case each (``test_x[sil]``, ``test_x[can]``). A marker narrows that per
test; a transport it excludes stays in the report as a *skipped* case with the reason (rather than being
deselected), so that a JUnit report shows what did not run and why.
"""
from __future__ import annotations

from typing import Iterable

import pytest

from pipebot.hil.contract.transports import ALL_TRANSPORTS

ONLY = "pipebot_transports"
EXCLUDE = "pipebot_skip_transports"
MARKERS = {
    ONLY: f"{ONLY}(*names): run this test over these transports only ({', '.join(ALL_TRANSPORTS)}); a requested "
          "transport not named is skipped with the reason",
    EXCLUDE: f"{EXCLUDE}(*names): never run this test over these transports (skipped with the reason)",
}


def _names(marker: pytest.Mark, where: str) -> set[str]:
    """The transports a marker names (``("sil", "can")``, or one list of them); a collection error otherwise."""
    args = marker.args[0] if len(marker.args) == 1 and isinstance(marker.args[0], (list, tuple)) else marker.args
    bad = [repr(a) for a in args if not isinstance(a, str) or a not in ALL_TRANSPORTS]
    if not args or bad or marker.kwargs:
        given = ", ".join([repr(a) for a in marker.args] + [f"{k}=..." for k in marker.kwargs])
        what = f"{', '.join(bad)} {'is not a transport' if len(bad) == 1 else 'are not transports'}; " if bad else ""
        # pytrace=False: the collection error is this line, not a traceback through the plug-in
        pytest.fail(f"{where}: @pytest.mark.{marker.name}({given}): {what}name one or more of "
                    f"{', '.join(ALL_TRANSPORTS)}", pytrace=False)
    return set(args)


def _parametrized_by_user(metafunc: pytest.Metafunc) -> bool:
    for m in metafunc.definition.iter_markers("parametrize"):
        names = m.args[0] if m.args else m.kwargs.get("argnames", ())
        if isinstance(names, str):
            names = [n.strip() for n in names.split(",")]
        if "pipebot_transport" in names:
            return True
    return False


def skip_reason(transport: str, only: set[str] | None, excluded: set[str]) -> str | None:
    """Why the markers keep ``transport`` from a test, or None when it runs."""
    if only is not None and transport not in only:
        return f"@pytest.mark.{ONLY}({', '.join(repr(t) for t in ALL_TRANSPORTS if t in only)}): not over {transport}"
    if transport in excluded:
        return f"@pytest.mark.{EXCLUDE}: not over {transport}"
    return None


def parametrize(metafunc: pytest.Metafunc, transports: Iterable[str]) -> None:
    """Parametrize ``metafunc``'s ``pipebot_transport`` over ``transports``, skipping what its markers exclude.

    A test that parametrizes ``pipebot_transport`` itself keeps its own values. The closest
    ``pipebot_transports`` marker (function over class over module) selects; every ``pipebot_skip_transports``
    on the way excludes.
    """
    if "pipebot_transport" not in metafunc.fixturenames or _parametrized_by_user(metafunc):
        return
    where = metafunc.definition.nodeid
    marker = metafunc.definition.get_closest_marker(ONLY)
    only = _names(marker, where) if marker is not None else None
    excluded: set[str] = set()
    for m in metafunc.definition.iter_markers(EXCLUDE):
        excluded |= _names(m, where)
    params = []
    for t in transports:
        reason = skip_reason(t, only, excluded)
        params.append(pytest.param(t, id=t, marks=[pytest.mark.skip(reason=reason)] if reason else []))
    # indirect: the pipebot_transport fixture runs, so that it can skip pil where its tools are missing
    metafunc.parametrize("pipebot_transport", params, indirect=True)
