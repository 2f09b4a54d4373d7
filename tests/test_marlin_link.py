"""The sans-I/O Marlin link without a pty: numbering, window, resends, probes, events, and the
exactly-once property under any interleaving of faults (hypothesis), against the virtual Marlin's
byte handler called directly and against scripted replies, on a clock the test advances."""

from __future__ import annotations

import dataclasses

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from fab.errors import BadInput, PrinterIOError
from fab.printers.marlin_link import (
    SYNC_WORDS,
    Execution,
    Fault,
    LinkError,
    MarlinLink,
    Note,
    Probing,
    Reset,
    Silent,
    StillPaused,
    frame,
    is_sync,
    program_commands,
    sync_words,
    xor_checksum,
)
from fab.profiles import load_profile
from fab.virtual.marlin import MarlinFaults, VirtualMarlin

PROTOCOL = {"M105", "M110 N0", "M108"}


def make_link(rx: int = 127, **kw) -> MarlinLink:
    args = dict(timeout_s=1.0, max_probes=3, resend_grace_s=0.5)
    args.update(kw)
    resend_limit = args.pop("resend_limit", 10)
    return MarlinLink(rx, resend_limit, **args)


def wire_lines(data: bytes) -> list[str]:
    return data.decode("ascii").splitlines()


def gcode(n: int) -> list[tuple[str, int]]:
    """n program commands shaped like the emitter's (travels, valve-switched prints)."""
    lines = ["G21", "G90", "G28"]
    i = 0
    while len(lines) < n:
        if i % 4 == 0:
            lines += ["M42 P4 S255", f"G1 X{20 + i % 50}.25 F300", "M42 P4 S0"]
        lines.append(f"G0 X{20 + i % 50}.5 Y{20 + i % 40}.75 Z1.3 F1200")
        i += 1
    return [(c, k) for k, c in enumerate(lines[:n])]


# ---- framing and the helpers ---------------------------------------------------------------------
def test_frame_numbers_and_checksums_a_line():
    assert frame(3, "G28") == f"N3 G28*{xor_checksum('N3 G28')}\n".encode()
    assert xor_checksum("N0 M110 N0") == 125  # Marlin's documented example


def test_no_head_of_a_framed_line_xors_to_zero_so_an_overflow_merge_fails_its_checksum():
    # found by hypothesis: "N95 G0 X69.5 Y" XORs to 0, so that head + the whole of line 97 passed
    # Marlin's checks (first number, last checksum) and ran as line 95
    merged = "N95 G0 X69.5 Y" + "N97 G0 X21.5 Y31.75 Z1.3 F1200"
    assert xor_checksum(merged) == xor_checksum("N97 G0 X21.5 Y31.75 Z1.3 F1200")
    wire = frame(95, "G0 X69.5 Y31.75 Z1.3 F1200").decode().strip()
    assert wire.startswith("N095 G0 X69.5 Y31.75")  # a leading zero: Marlin's strtol reads 95
    heads = [wire[:k] for k in range(1, len(wire) + 1)]
    assert all(xor_checksum(h) != 0 for h in heads)
    fw = VirtualMarlin(PROFILE, require_homing=False)
    fw(frame(0, "M110 N0") + frame(1, "G28"))
    for cut in heads[:-1]:  # any cut of line 2 followed by a whole line 3 is refused
        before = list(fw.executed)
        out = fw((cut + "\n").encode()[:-1] + frame(3, "G0 X21.5 Y31.75 Z1.3 F1200"))
        assert b"Resend: 2" in out and fw.executed == before, (cut, out)
    lines = [frame(n, command).decode().strip() for n, (command, _) in enumerate(gcode(5000), 1)]
    exposed = [w for w in lines if not all(xor_checksum(w[:k]) for k in range(1, len(w) + 1))]
    plain = [f"N{n} {c}" for n, (c, _) in enumerate(gcode(5000), 1)]
    exposed_plain = [w for w in plain if not all(xor_checksum(w[:k]) for k in range(1, len(w) + 1))]
    assert len(exposed) < 0.01 * len(lines) and len(exposed_plain) > 0.1 * len(lines)


def test_program_commands_drop_comments_and_blanks():
    assert program_commands(["; header", "", "G28 ; home", "  G0 X1"]) == [("G28", 2), ("G0 X1", 3)]
    assert program_commands(["G28", "G0 X1"], start_at=1) == [("G0 X1", 1)]


def test_sync_words_and_is_sync():
    assert is_sync("G4 P10", SYNC_WORDS) and is_sync("g04 s1", SYNC_WORDS) and is_sync("M400", SYNC_WORDS)
    assert is_sync("M84", SYNC_WORDS) and not is_sync("M84 S30", SYNC_WORDS)  # M84 S: a timeout only
    assert not is_sync("G1 X1", SYNC_WORDS) and not is_sync("", SYNC_WORDS)
    profile = load_profile("marlin-pneumatic")
    assert sync_words(profile) >= SYNC_WORDS


def test_execution_counts_lines_executed_at_each_sync():
    ex = Execution(SYNC_WORDS)
    assert ex.confirm(0, "G0 X1") == [] and ex.confirm(1, "G1 X2") == []
    assert ex.confirm(None, "M400") == [0, 1] and ex.queued == []
    assert ex.confirm(2, "G4 P0") == [2]  # its own ok: it ran, and everything before it


# ---- the window --------------------------------------------------------------------------------
def test_next_bytes_never_overfills_the_receive_buffer():
    link = make_link(rx=64)
    link.start(gcode(40), 0.0)
    data = link.next_bytes()
    assert 0 < len(data) <= 64 and link.in_flight == len(data)
    assert link.next_bytes() == b""  # the window is full until an answer comes
    link.receive("ok", 0.0)
    more = link.next_bytes()
    assert link.in_flight <= 64 and len(more) <= 64 - (len(data) - len(wire_lines(data)[0]) - 1)
    assert link.max_in_flight <= 64


def test_a_smaller_budget_sends_less_and_a_lone_line_always_goes():
    link = make_link(rx=127)
    link.start(gcode(10), 0.0)
    first = link.next_bytes(budget=1)
    assert len(wire_lines(first)) == 1  # alone on the wire: it goes whatever the budget


def test_lines_are_numbered_from_one_after_restart():
    link = make_link()
    link.start([("G28", 0), ("G0 X1", 1)], 0.0)
    assert wire_lines(link.next_bytes()) == [
        frame(1, "G28").decode().strip(),
        frame(2, "G0 X1").decode().strip(),
    ]


def test_ok_settles_the_oldest_line_and_done_after_the_last():
    link = make_link()
    link.start([("G28", 0), ("G0 X1", 1)], 0.0)
    link.next_bytes()
    link.receive("ok", 0.0)
    assert [(c.n, c.index, c.command) for c in link.confirmed()] == [(1, 0, "G28")]
    assert not link.done
    link.receive("ok", 0.0)
    assert [c.index for c in link.confirmed()] == [1]
    link.next_bytes()
    assert link.done and not link.busy


def test_advanced_ok_settles_every_line_up_to_its_number():
    link = make_link()
    link.start(gcode(5), 0.0)
    link.next_bytes()
    link.receive("ok N3 P15 B3", 0.0)
    assert [c.n for c in link.confirmed()] == [1, 2, 3]
    link.receive("ok", 0.0)  # with ADVANCED_OK a bare ok is an error's, not a line's
    assert list(link.confirmed()) == []


def test_check_refuses_a_line_no_firmware_can_take():
    link = make_link()
    with pytest.raises(BadInput, match="program line 2"):
        link.check([("G28", 0), ("G1 X" + "1" * 120, 1)])
    with pytest.raises(BadInput, match="characters"):
        link.check([("G1 X1 é", 4)])
    link.check([("M117 " + "x" * 200, 0)])  # a display message is shortened to fit instead


def test_a_long_message_is_shortened_to_fit_marlins_line():
    link = make_link()
    link.start([("M117 " + "word " * 40, 0)], 0.0)
    (line,) = wire_lines(link.next_bytes())
    assert len(line) + 1 <= 96 and line.startswith("N1 M117 word")


def test_an_over_long_line_at_send_time_is_an_io_error():
    link = make_link()
    link.start([("G1 X" + "1" * 120, 0)], 0.0)
    with pytest.raises(PrinterIOError, match="MAX_CMD_SIZE"):
        link.next_bytes()


# ---- resends -----------------------------------------------------------------------------------
def _sent(link: MarlinLink) -> list[int]:
    return [int(line.split(" ", 1)[0][1:]) for line in wire_lines(link.next_bytes())]


def test_resend_rewinds_and_the_echoes_of_lines_on_the_wire_are_ignored():
    link = make_link(rx=1000)
    link.start(gcode(6), 0.0)
    assert _sent(link) == [1, 2, 3, 4, 5, 6]
    link.receive("ok", 0.0)  # line 1
    link.receive("Error:checksum mismatch, Last Line: 1", 0.0)
    assert link.receive("Resend: 2", 0.0) is None
    link.receive("ok", 0.0)  # Marlin <= 2.0.x: the Resend's own ok (learnt now)
    assert link.ok_after_resend is True
    for _ in range(4):  # lines 3..6 were on the wire: each one is refused with the same request
        link.receive("Error:Line Number is not Last Line Number+1, Last Line: 1", 0.0)
        assert link.receive("Resend: 2", 0.0) is None
        link.receive("ok", 0.0)
    assert link.stats["resends"] == 1 and link.stats["ignored_resends"] == 4
    assert _sent(link) == [2, 3, 4, 5, 6]  # the same bytes again, from line 2
    assert [c.n for c in link.confirmed()] == [1]


def test_a_keepalive_between_a_resend_and_its_ok_does_not_teach_the_wrong_habit():
    # found by hypothesis: the busy line was taken for "no ok after Resend", so the next error's ok
    # settled the line it refused, and the Resend after it looked like a reset
    link = make_link(rx=1000)
    link.start(gcode(4), 0.0)
    _sent(link)
    link.receive("Error:Line Number is not Last Line Number+1, Last Line: 0", 0.0)
    link.receive("Resend: 1", 0.0)
    link.receive("echo:busy: processing", 0.0)
    link.receive("ok", 0.0)
    assert link.ok_after_resend is True and list(link.confirmed()) == []
    link.receive("Error:checksum mismatch, Last Line: 0", 0.0)
    link.receive("busy: processing", 0.0)
    assert link.receive("Resend: 1", 0.0) is None
    link.receive("ok", 0.0)  # that Resend's own ok: swallowed, line 1 is not confirmed
    assert list(link.confirmed()) == [] and link.acked == 0


def test_an_ok_garbled_into_printable_text_after_the_first_resend_teaches_no_habit():
    # found by hypothesis (seed 7235): "%k" after the first Resend taught "no ok after Resend", so a
    # later error's ok settled the line it refused
    link = make_link(rx=1000)
    link.start(gcode(4), 0.0)
    _sent(link)
    link.receive("Error:checksum mismatch, Last Line: 0", 0.0)
    link.receive("Resend: 1", 0.0)
    assert link.receive("%k", 0.0) == Note("unrecognised reply ignored")
    assert link.ok_after_resend is None
    _sent(link)
    link.receive("Error:checksum mismatch, Last Line: 0", 0.0)
    link.receive("%%\x87@?d: 1".replace("\x87", "?"), 0.0)  # the Resend, garbled
    link.receive("ok", 0.0)  # that error's own ok: line 1 is not confirmed
    assert list(link.confirmed()) == [] and link.acked == 0


def test_without_an_ok_after_resend_the_habit_is_learnt_after_the_grace():
    link = make_link(rx=1000, resend_grace_s=0.5)
    link.start(gcode(3), 0.0)
    _sent(link)
    link.receive("Error:checksum mismatch, Last Line: 0", 0.0)
    link.receive("Resend: 1", 0.0)
    assert link.next_bytes() == b""  # waiting to learn whether an ok follows
    link.expire(0.4)
    assert link.next_bytes() == b""
    link.expire(0.6)
    assert link.ok_after_resend is False and _sent(link) == [1, 2, 3]


def test_a_resend_of_a_confirmed_line_is_a_reset_and_of_an_unsent_line_a_link_error():
    link = make_link(rx=1000)
    link.start(gcode(3), 0.0)
    _sent(link)
    link.receive("ok", 0.0)
    link.receive("ok", 0.0)
    assert isinstance(link.receive("Resend: 1", 0.0), Reset)
    link2 = make_link(rx=1000)
    link2.start(gcode(3), 0.0)
    _sent(link2)
    event = link2.receive("Resend: 9", 0.0)
    assert isinstance(event, LinkError) and "never sent" in event.text


def test_too_many_resends_of_one_line_stop_the_link():
    link = make_link(rx=1000, resend_limit=2)
    link.start(gcode(2), 0.0)
    link.ok_after_resend = True
    events = []
    for _ in range(3):
        _sent(link)
        link.receive("Error:checksum mismatch, Last Line: 0", 0.0)
        events.append(link.receive("Resend: 1", 0.0))
        link.receive("ok", 0.0)
    assert (
        events[:2] == [None, None] and isinstance(events[2], LinkError) and "resent 2 times" in events[2].text
    )


# ---- other replies -----------------------------------------------------------------------------
def test_start_is_a_reset_an_error_a_fault_noise_a_note():
    link = make_link()
    link.start(gcode(3), 0.0)
    link.next_bytes()
    assert isinstance(link.receive("start", 0.0), Reset)
    # a refusal names the line it answers: the oldest in flight (N1, program index 0)
    assert link.receive("Error:Printer halted. kill() called!", 0.0) == Fault(
        "Printer halted. kill() called!", 1, 0
    )
    assert link.receive('echo:Unknown command: "G99"', 0.0) == Fault('Unknown command: "G99"', 1, 0)
    assert link.receive("o\x8bk", 0.0) == Note("garbled reply ignored") and link.stats["garbled"] == 1
    assert link.receive("hello", 0.0) == Note("unrecognised reply ignored")
    assert link.receive("echo:busy: processing", 0.0) is None
    assert link.receive("", 0.0) is None


def test_a_garbled_reply_swallows_the_next_ok():
    link = make_link()
    link.start(gcode(3), 0.0)
    link.next_bytes()
    link.receive("Res\x8bnd: 1", 0.0)  # maybe a Resend whose ok comes next: that ok settles nothing
    link.receive("ok", 0.0)
    assert list(link.confirmed()) == []


# ---- silence: probes and giving up -------------------------------------------------------------
def test_silence_probes_with_m105_whose_answer_confirms_everything_before_it():
    link = make_link(rx=1000, timeout_s=1.0)
    link.start(gcode(3), 0.0)
    _sent(link)
    assert link.check_silence(0.5, False) is None
    assert link.check_silence(1.5, False) == Probing(1) and link.in_flight == 0
    (probe,) = wire_lines(link.next_bytes())
    assert probe == frame(4, "M105").decode().strip() and link.stats["probes"] == 1
    link.receive("ok T:0.00 /0.00", 1.6)
    assert [c.n for c in link.confirmed()] == [1, 2, 3, 4]


def test_busy_keepalives_keep_the_probe_count_down_and_silence_gives_up():
    link = make_link(rx=1000, timeout_s=1.0, max_probes=2)
    link.start(gcode(2), 0.0)
    link.next_bytes()
    now = 0.0
    events = []
    for _ in range(3):
        now += 1.5
        events.append(link.check_silence(now, False))
        link.next_bytes()
    assert events == [Probing(1), Probing(2), Silent(3, 1)]
    link.receive("busy: processing", now)
    assert link.check_silence(now + 1.5, False) == Probing(1)  # busy: counts as heard


# ---- the operator pause ------------------------------------------------------------------------
def test_an_operator_pause_holds_the_stream_is_asked_once_and_released_with_m108():
    link = make_link(rx=1000, timeout_s=1.0, max_probes=1)
    link.start([("G28", 0), ("M0 Swap the syringe", 1), ("G0 X1", 2)], 0.0)
    assert _sent(link) == [1, 2]  # nothing after the M0
    assert link.pause_to_ask(0.0) is None  # the G28 is not confirmed yet
    link.receive("ok", 0.0)
    assert link.pause_to_ask(0.1) == "Swap the syringe"
    assert link.pause_to_ask(0.2) is None  # asked once
    link.release()
    (m108,) = wire_lines(link.next_bytes())
    assert m108 == frame(3, "M108").decode().strip()
    # released, the M0 still holds and all is silent: release again, then give up
    assert link.check_silence(1.5, True) is None
    assert wire_lines(link.next_bytes()) == [frame(4, "M108").decode().strip()]
    assert link.check_silence(3.0, True) == StillPaused(2)


def test_without_an_operator_the_pause_waits_without_probing():
    link = make_link(rx=1000, timeout_s=1.0)
    link.start([("M0 wait", 0), ("G0 X1", 1)], 0.0)
    link.next_bytes()
    assert link.pause_to_ask(0.0) == "wait"
    assert link.check_silence(100.0, False) is None


# ---- exactly once, in order, under any interleaving of faults ----------------------------------
def drive(link: MarlinLink, reply, commands, *, busy=None, step_s: float = 0.3, limit: int = 200_000):
    """Stream ``commands`` through ``link`` to ``reply(bytes) -> bytes`` (a firmware) as the driver
    does, on a clock this loop advances; returns the confirmed lines. ``busy``: an iterator of
    booleans, True inserts a ``busy: processing`` line before a reply line."""
    now = 0.0
    link.restart(0)
    for _ in range(50):  # the handshake: M110 until an ok (it may be lost or garbled too)
        if any(
            t.strip() == "ok" or t.startswith("ok ")
            for t in reply(frame(0, "M110 N0")).decode("latin-1").split("\n")
        ):
            break
    else:
        raise AssertionError("no ok to M110")
    link.start([*commands, ("M400", None)], now)
    confirmed = []
    for _ in range(limit):
        link.expire(now)
        confirmed += link.confirmed()
        data = link.next_bytes()
        assert link.in_flight <= link.rx_buffer_bytes
        received = reply(data) if data else b""
        confirmed += link.confirmed()
        link.prune()
        if link.done:
            return confirmed
        lines = [
            t.rstrip("\r") for t in received.decode("latin-1").split("\n")[:-1]
        ]  # as the driver: \n only
        if busy is not None:
            lines = [
                x for line in lines for x in (["busy: processing"] if next(busy, False) else []) + [line]
            ]
        if lines:
            link.heard(now)
        for line in lines:
            event = link.receive(line, now)
            assert not isinstance(event, (Fault, Reset, LinkError)), event
        if not lines:
            now += step_s
        event = link.check_silence(now, False)
        assert not isinstance(event, (Silent, StillPaused)), event
    raise AssertionError("the stream did not finish")


def _check_exactly_once(commands, confirmed, executed):
    assert [c.index for c in confirmed if c.index is not None] == [k for _, k in commands]
    assert [c for c in executed if c not in PROTOCOL] == [c for c, _ in commands] + ["M400"]


PROFILE = load_profile("marlin-pneumatic")


@settings(max_examples=40, deadline=None)
# found by hypothesis: the last line's ok and then probe answers lost; each answer settles only up to
# the first probe booked, so the probes booked outnumbered the answers forever (the link waited for
# every probe to be answered before it was done)
@example(seed=210, rates=(0.0, 0.0, 0.0, 0.08, 0.0), ok_after_resend=True, advanced_ok=True, rx=127,
         busy=[False, False, False, True, False, False])  # fmt: skip
# found by hypothesis: a busy: line between the first Resend and its ok taught the link "no ok after
# Resend"; a later error's ok then settled the line it refused (busy lines now teach nothing)
@example(seed=2377, rates=(0.08, 0.08, 0.08, 0.08, 0.0), ok_after_resend=True, advanced_ok=False, rx=64,
         busy=[False, False, False, False, False, False, False, False, True])  # fmt: skip
# found by hypothesis: the Resend's ok garbled into printable text ("%k") taught the same wrong habit
@example(seed=7235, rates=(0.02, 0.0, 0.0, 0.02, 0.08), ok_after_resend=True, advanced_ok=False, rx=64,
         busy=[])  # fmt: skip
@given(
    seed=st.integers(0, 10_000),
    rates=st.tuples(*[st.sampled_from([0.0, 0.02, 0.08])] * 5),
    ok_after_resend=st.booleans(),
    advanced_ok=st.booleans(),
    rx=st.sampled_from([64, 127, 255]),
    busy=st.lists(st.booleans(), max_size=50),
)
@pytest.mark.slow
def test_every_line_is_executed_exactly_once_in_order_under_any_faults(
    seed, rates, ok_after_resend, advanced_ok, rx, busy
):
    """Lost oks, corrupted and lost lines, spurious resend requests, garbled replies and busy
    keepalives, in any mix: the virtual Marlin (its byte handler, no pty) executes every program
    line exactly once, in order, and the link confirms each once, in order."""
    resend, checksum, lose, drop_ok, garble = rates
    faults = MarlinFaults(
        seed=seed, resend=resend, checksum=checksum, lose=lose, drop_ok=drop_ok, garble=garble
    )
    profile = dataclasses.replace(
        PROFILE, connection=dataclasses.replace(PROFILE.connection, rx_buffer_bytes=rx)
    )
    fw = VirtualMarlin(
        profile, faults=faults, ok_after_resend=ok_after_resend, advanced_ok=advanced_ok, strict_buffer=True
    )
    commands = gcode(120)
    link = make_link(rx=rx, resend_limit=50, max_probes=50)
    confirmed = drive(link, fw, commands, busy=iter(busy))
    _check_exactly_once(commands, confirmed, fw.executed)
    assert fw.overflow_bytes == 0


class Scripted:
    """A firmware whose every answer is decided by a script: per received line, one of
    ok | lost-ok | corrupt (checksum error + Resend) | spurious (Resend of a good line) | garbled-ok.
    It checks line numbers as Marlin does, so a skipped or repeated line would show."""

    def __init__(self, script, ok_after_resend: bool):
        self.script, self.ok_after_resend = iter(script), ok_after_resend
        self.last_n, self.executed = 0, []

    def _error(self, text: str) -> list[str]:
        out = [f"Error:{text}, Last Line: {self.last_n}", f"Resend: {self.last_n + 1}"]
        return [*out, "ok"] if self.ok_after_resend else out

    def __call__(self, data: bytes) -> bytes:
        out: list[str] = []
        for raw in wire_lines(data):
            body, _, cs = raw.rpartition("*")
            head, _, command = body.partition(" ")
            command = command.lstrip(" ")  # Marlin's parser skips the spaces after N<n>
            n = int(head[1:])
            assert int(cs) == xor_checksum(body)
            if command.startswith("M110"):
                self.last_n = 0
                out.append("ok")
                continue
            if n != self.last_n + 1:
                out += self._error("Line Number is not Last Line Number+1")
                continue
            what = next(self.script, "ok")
            if what in ("corrupt", "spurious"):
                out += self._error("checksum mismatch")
                continue
            self.last_n = n
            self.executed.append(command)
            if command == "M105":
                out.append("ok T:0.00 /0.00 B:0.00 /0.00")
            elif what == "garbled-ok":
                out.append("o\x8bk")
            elif what != "lost-ok":
                out.append("ok")
        return "".join(f"{line}\n" for line in out).encode("latin-1")


@settings(max_examples=60, deadline=None)
@given(
    script=st.lists(
        st.sampled_from(["ok", "ok", "ok", "lost-ok", "corrupt", "spurious", "garbled-ok"]), max_size=80
    ),
    ok_after_resend=st.booleans(),
    rx=st.sampled_from([48, 127]),
)
@pytest.mark.slow
def test_scripted_faults_never_skip_or_repeat_a_line(script, ok_after_resend, rx):
    fw = Scripted(script, ok_after_resend)
    commands = gcode(40)
    confirmed = drive(make_link(rx=rx, resend_limit=100, max_probes=100), fw, commands)
    _check_exactly_once(commands, confirmed, fw.executed)


@settings(max_examples=25, deadline=None)
# found by hypothesis: an overflow cut line 95 after a head XORing to 0 and line 97 ran into it; the
# merge passed the checksum and ran as line 95 (frame now gives no line such a head)
@example(seed=10000, fw_rx=48, ok_after_resend=False, noise=0.02)
# found by hypothesis once merges failed their checksum: with the window restored (the heads of cut
# lines spoiling lines sent alone looked like noise), every burst overflowed and left a head that
# spoilt the next line: line 65 refused 50 times (now sent alone after two requests)
@example(seed=35, fw_rx=48, ok_after_resend=True, noise=0.02)
@example(seed=46, fw_rx=48, ok_after_resend=True, noise=0.02)
@given(
    seed=st.integers(0, 10_000),
    fw_rx=st.sampled_from([48, 64, 100]),
    ok_after_resend=st.booleans(),
    noise=st.sampled_from([0.0, 0.02]),
)
@pytest.mark.slow
def test_a_firmware_buffer_smaller_than_the_profile_says_is_found_and_every_line_runs_once(
    seed, fw_rx, ok_after_resend, noise
):
    """The link's window is the profile's 127 bytes; the firmware holds fewer and loses the rest, as a
    UART ring does. The window falls back to one that fits, every line runs once, in order."""
    fw = VirtualMarlin(
        PROFILE, rx_buffer_bytes=fw_rx, ok_after_resend=ok_after_resend,
        faults=MarlinFaults(seed=seed, resend=noise, drop_ok=noise),
    )  # fmt: skip
    commands = gcode(150)
    link = make_link(rx=127, resend_limit=50, max_probes=50)
    confirmed = drive(link, fw, commands)
    _check_exactly_once(commands, confirmed, fw.executed)
    assert fw.overflow_bytes > 0 and link.window.smallest_bytes <= fw_rx  # found (noise may restore it)


def test_a_line_requested_again_twice_goes_alone():
    link = make_link(rx=1000)
    link.start(gcode(6), 0.0)
    link.ok_after_resend = True
    for tries in range(3):
        sent = _sent(link)
        assert sent == ([1, 2, 3, 4, 5, 6] if tries == 0 else [1, 2, 3, 4, 5, 6][: 6 if tries < 2 else 1])
        link.receive("Error:checksum mismatch, Last Line: 0", 0.0)
        link.receive("Resend: 1", 0.0)
        link.receive("ok", 0.0)
        for _ in range(len(sent) - 1):  # the lines behind it, refused as they arrive
            link.receive("Error:Line Number is not Last Line Number+1, Last Line: 0", 0.0)
            link.receive("Resend: 1", 0.0)
            link.receive("ok", 0.0)
    assert _sent(link) == [1]  # alone: nothing behind it until it is answered
    link.receive("ok", 0.0)
    assert _sent(link) == [2, 3, 4, 5, 6]


def test_a_line_alone_spoilt_by_the_head_of_a_cut_line_is_not_taken_for_noise():
    from fab.printers.marlin_window import OverflowWatch

    w = OverflowWatch(127)
    w.window_bytes = 63  # reduced
    for sent in range(0, 40, 2):  # a line behind others refused (its head stays), then one alone
        assert w.refused(sent, 30, 60) is None or w.window_bytes < 63
        w.refused(sent + 1, 30, 30)
    assert w.window_bytes <= 63  # never restored on that evidence


def test_overflow_watch_halves_on_the_pattern_and_not_on_noise():
    import random

    from fab.printers.marlin_window import OverflowWatch, WindowRestored

    # noise: 20 % of lines refused whatever their fill (a quarter of them sent alone): reductions it
    # sets off are taken back once lines sent alone are refused too, so it never settles small
    # (at this extreme rate the window is reduced about half the time)
    rng, w, windows, events = random.Random(1), OverflowWatch(127), [], []
    for sent in range(2000):
        fill = 30 if rng.random() < 0.25 else rng.randrange(31, w.window_bytes + 31)
        events.append(w.refused(sent, 30, fill) if rng.random() < 0.2 else w.answered(sent, fill))
        windows.append(w.window_bytes)
    assert sum(windows) / len(windows) > 48 and windows[-200:].count(0) < 200
    assert any(isinstance(e, WindowRestored) for e in events)
    # overflow: a 40-byte buffer refuses exactly the lines sent with more than 40 bytes in flight
    w, steps = OverflowWatch(127), []
    for sent in range(2000):
        fill = [30, 60, 90, 120][sent % 4] % (w.window_bytes + 1) or 30
        steps.append(w.refused(sent, 30, fill) if fill > 40 else w.answered(sent, fill))
    reduced = [e for e in steps if e is not None]
    assert [e.new_bytes for e in reduced] == [63, 31]  # halved while lines still overflow, then they fit
    assert [e.first for e in reduced] == [True, False] and w.window_bytes == 31
    assert "rx_buffer_bytes (127)" in reduced[0].text and "from 127 to 63 bytes" in reduced[0].text
