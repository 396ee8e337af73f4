"""Log lines: logfmt quoting, and syslog priorities for journald (common.logs)."""

import logging

from common.logs import kv, setup_logging


def test_kv_quotes_what_logfmt_parsers_would_misread():
    assert kv(a=1, b="x y", c="k=v", d='say "hi"', e="two\nlines", f="") == \
        'a=1 b="x y" c="k=v" d="say \'hi\'" e="two\\nlines" f=""'


def test_journald_lines_carry_their_priority(monkeypatch, capfd):
    import os
    import sys

    st = os.fstat(sys.stderr.fileno())
    monkeypatch.setenv("JOURNAL_STREAM", f"{st.st_dev}:{st.st_ino}")  # stderr is "the journal"
    setup_logging("debug")
    log = logging.getLogger("uavfuse.test")
    log.error("bad %s", "thing")
    log.warning("w")
    log.info("i")
    log.debug("d")
    lines = capfd.readouterr().err.splitlines()
    assert [ln[:3] for ln in lines] == ["<3>", "<4>", "<6>", "<7>"], lines
    monkeypatch.setenv("JOURNAL_STREAM", "1:2")  # inherited by a process whose stderr is something else
    setup_logging("info")
    log.error("plain")
    assert not capfd.readouterr().err.startswith("<")
