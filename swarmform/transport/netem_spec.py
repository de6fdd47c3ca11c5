"""tc-netem specification strings and netem profile files (pure parsing, no emulation).

The vocabulary and defaults follow ``tc-netem(8)`` and iproute2's ``tc/q_netem.c`` parser::

    OPTIONS := [ limit PACKETS ]
               [ delay TIME [ JITTER [ CORRELATION ]] ]
               [ distribution { uniform | normal | pareto | paretonormal } ]
               [ loss { [random] PERCENT [ CORRELATION ] |
                        state P13 [ P31 [ P32 [ P23 [ P14 ]]]] |
                        gemodel P [ R [ 1-H [ 1-K ]]] } ]
               [ corrupt PERCENT [ CORRELATION ] ]
               [ duplicate PERCENT [ CORRELATION ] ]
               [ reorder PERCENT [ CORRELATION ] ] [ gap DISTANCE ]
               [ rate RATE [ PACKETOVERHEAD [ CELLSIZE [ CELLOVERHEAD ]]] ]

Parsing rules taken from iproute2 (so a spec that ``tc`` accepts means the same thing here):

* a PERCENT is ``20%`` or a bare ``20`` (both mean 20 %, as tc's ``parse_percent``); it must lie
  in [0, 100] (tc silently wraps larger values, we reject them);
* optional positional arguments are consumed while the next token starts with a digit
  (tc's ``NEXT_IS_NUMBER``), so ``delay 100ms 10ms 25%`` is delay, jitter, correlation;
* TIME takes a unit: ``s``/``sec``/``secs``, ``ms``/``msec``/``msecs``, ``us``/``usec``/``usecs``,
  ``ns``/``nsec``/``nsecs`` (case-insensitive, as tc's ``get_time64``).  tc reads a bare number
  as microseconds; we reject it because ``delay 100`` is far too easy to misread;
* RATE uses tc's suffixes (case-insensitive): ``bit``, ``kbit``, ``mbit``, ``gbit``, ``tbit``
  (powers of 1000), ``kibit``, ``mibit``, ``gibit``, ``tibit`` (powers of 1024), ``bps``,
  ``kbps``, ``mbps``, ``gbps``, ``tbps`` (BYTES per second, powers of 1000), ``kibps`` ...
  (bytes, powers of 1024); a bare number is bit/s;
* defaults when arguments are omitted are iproute2's: ``gemodel P`` sets R = 1 − P, 1−H = 100 %
  (lose everything in the bad state), 1−K = 0 % (no loss in the good state); ``state P13`` sets
  P31 = 1 − P13, P32 = 0, P23 = 100 %, P14 = 0 (which degenerates to Bernoulli loss with rate P13);
  ``limit`` defaults to 1000 packets; ``reorder`` without ``gap`` means gap 1;
* ``reorder`` needs a ``delay`` ("reordering not possible without specifying some delay"),
  ``gap`` needs ``reorder``, ``distribution`` needs delay and jitter — same checks as tc;
* ``drop`` is accepted for ``loss`` and ``latency`` for ``delay`` (tc synonyms).  tc's prefix
  abbreviations (``del``, ``dup``) are not accepted.  ``ecn``, ``slot``, ``seed``,
  ``loss trace`` and custom distribution files have no meaning in-process and are rejected.

Netem profile TOML (see also configs/netem/README.md)::

    description = "free text"                       # optional
    default = "loss gemodel 5% 30% delay 100ms 20ms distribution normal"   # every link
    partition = [["uav1", "uav2"], ["uav3"]]         # optional, active from t = 0
    [[link]]                  # optional per-directed-link override; "*" matches any agent id
    src = "uav1"
    dst = "*"
    spec = "loss 40%"         # replaces the default for this link (no merging of options)
    [[schedule]]              # a phase starting at at_s (seconds since run start)
    at_s = 20.0
    default = "loss 40%"
    [[schedule]]
    at_s = 40.0
    partition = { north = ["uav1", "uav2"], south = ["uav3", "uav4"] }   # named groups
    [[schedule.link]]         # per-link overrides for this phase only
    src = "*"
    dst = "uav4"
    spec = "delay 50ms"

Phase semantics: for t ≥ at_s of phase k (and before phase k+1), phase k applies.  Every phase is
complete: a key that a ``[[schedule]]`` entry omits (``default``, ``partition``, ``link``) takes the
TOP-LEVEL value, not the previous phase's — so a phase never silently inherits a partition from
an earlier phase.  Write ``partition = []`` / ``link = []`` in a phase to clear top-level values.
Before the first ``at_s`` the top-level values apply.  ``at_s`` must be finite, ≥ 0 and strictly
increasing.  Link overrides: the most specific match wins (exact src and dst, then one exact
side, then ``"*"``/``"*"``), later entries win ties.  A partition is a list of groups (or a
table of named groups); a message between agents in different groups is dropped; agents listed
in no group are not partitioned from anyone; an agent may be in at most one group.
"""

from __future__ import annotations

import itertools
import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from decimal import Context, Decimal
from pathlib import Path
from typing import Literal

DEFAULT_LIMIT_PACKETS = 1000
"""netem's default queue limit (``struct tc_netem_qopt opt = { .limit = 1000 }`` in tc)."""

Distribution = Literal["uniform", "normal", "pareto", "paretonormal"]
DISTRIBUTIONS: tuple[Distribution, ...] = ("uniform", "normal", "pareto", "paretonormal")

_TIME_DIVISORS: Mapping[str, float] = {
    "s": 1.0,
    "sec": 1.0,
    "secs": 1.0,
    "ms": 1e3,
    "msec": 1e3,
    "msecs": 1e3,
    "us": 1e6,
    "usec": 1e6,
    "usecs": 1e6,
    "ns": 1e9,
    "nsec": 1e9,
    "nsecs": 1e9,
}
_RATE_SCALES_BIT_S: Mapping[str, float] = {
    "bit": 1.0,
    "kibit": 1024.0,
    "kbit": 1e3,
    "mibit": 1024.0**2,
    "mbit": 1e6,
    "gibit": 1024.0**3,
    "gbit": 1e9,
    "tibit": 1024.0**4,
    "tbit": 1e12,
    "bps": 8.0,
    "kibps": 8.0 * 1024.0,
    "kbps": 8e3,
    "mibps": 8.0 * 1024.0**2,
    "mbps": 8e6,
    "gibps": 8.0 * 1024.0**3,
    "gbps": 8e9,
    "tibps": 8.0 * 1024.0**4,
    "tbps": 8e12,
}
_NUMBER_RE = re.compile(r"^[0-9]+(?:\.[0-9]*)?(?:[eE][-+]?[0-9]+)?|^\.[0-9]+(?:[eE][-+]?[0-9]+)?")
_EXACT = Context(prec=1200)  # wide enough that +, −, ×, ÷ by powers of ten are exact here
_UNSUPPORTED = {
    "ecn": "ECN marking has no meaning for in-process messages",
    "slot": "slotting is not emulated",
    "seed": "the seed comes from the emulator (LinkEmulator/NetworkEmulator seed argument)",
}


# --------------------------------------------------------------------------- spec dataclasses


def _check_probability(name: str, value: float) -> None:
    if not (math.isfinite(value) and 0.0 <= value <= 1.0):
        raise ValueError(f"{name}: probability {value!r} is not in [0, 1]")


@dataclass(frozen=True)
class RandomLoss:
    """``loss random PERCENT [CORRELATION]``: independent loss with probability ``probability``.

    netem drops when ``loss >= get_crandom(loss_cor)``; with correlation ρ > 0 the uniform is
    the correlated generator's output (see ``swarmform.transport.netem``).
    """

    probability: float
    correlation: float = 0.0

    def __post_init__(self) -> None:
        _check_probability("loss random", self.probability)
        _check_probability("loss random correlation", self.correlation)


@dataclass(frozen=True)
class GilbertElliottLoss:
    """``loss gemodel p [r [1-h [1-k]]]`` (netem ``loss_gilb_ell``).

    ``p_good_to_bad`` = p, ``p_bad_to_good`` = r, ``loss_in_bad`` = 1−h,
    ``loss_in_good`` = 1−k.  Per packet netem first decides the loss from the CURRENT state,
    then moves the chain.  Stationary bad-state probability π_B = p/(p+r); loss rate
    π_G(1−k) + π_B(1−h).
    """

    p_good_to_bad: float
    p_bad_to_good: float
    loss_in_bad: float = 1.0
    loss_in_good: float = 0.0

    def __post_init__(self) -> None:
        _check_probability("loss gemodel p", self.p_good_to_bad)
        _check_probability("loss gemodel r", self.p_bad_to_good)
        _check_probability("loss gemodel 1-h", self.loss_in_bad)
        _check_probability("loss gemodel 1-k", self.loss_in_good)


@dataclass(frozen=True)
class FourStateLoss:
    """``loss state p13 [p31 [p32 [p23 [p14]]]]`` (netem ``loss_4state``, the GI model).

    States: 1 = received in a gap period, 2 = received in a burst, 3 = lost in a burst,
    4 = isolated loss in a gap.  Transitions per packet: from 1 go to 4 w.p. p14, to 3 w.p. p13;
    from 2 to 3 w.p. p23; from 3 to 2 w.p. p32, to 1 w.p. p31; from 4 always to 1.  The packet
    is lost iff the state it moves INTO is 3 or 4.  We require p13 + p14 ≤ 1 and p31 + p32 ≤ 1
    (the kernel does not check; larger sums are meaningless there).
    """

    p13: float
    p31: float
    p32: float = 0.0
    p23: float = 1.0
    p14: float = 0.0

    def __post_init__(self) -> None:
        for name in ("p13", "p31", "p32", "p23", "p14"):
            _check_probability(f"loss state {name}", getattr(self, name))
        if self.p13 + self.p14 > 1.0 + 1e-12:
            raise ValueError(f"loss state: p13 + p14 = {self.p13 + self.p14!r} exceeds 1")
        if self.p31 + self.p32 > 1.0 + 1e-12:
            raise ValueError(f"loss state: p31 + p32 = {self.p31 + self.p32!r} exceeds 1")


LossModel = RandomLoss | GilbertElliottLoss | FourStateLoss


@dataclass(frozen=True)
class Delay:
    """``delay TIME [JITTER [CORRELATION]] [distribution D]`` (netem ``tabledist``).

    Without a table (``uniform``, netem's actual default — the man page's "default is Normal"
    is stale: the kernel's ``tabledist`` uses uniform when no table was loaded) the delay is
    uniform in [delay − jitter, delay + jitter); with a table it is delay + jitter·T(U).
    """

    delay_s: float
    jitter_s: float = 0.0
    correlation: float = 0.0
    distribution: Distribution = "uniform"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.delay_s) and self.delay_s >= 0.0):
            raise ValueError(f"delay: {self.delay_s!r} s is not a finite time >= 0")
        if not (math.isfinite(self.jitter_s) and self.jitter_s >= 0.0):
            raise ValueError(f"delay: jitter {self.jitter_s!r} s is not a finite time >= 0")
        _check_probability("delay correlation", self.correlation)
        if self.distribution not in DISTRIBUTIONS:
            raise ValueError(f"distribution: unknown {self.distribution!r}")


@dataclass(frozen=True)
class Chance:
    """``duplicate PERCENT [CORRELATION]`` or ``corrupt PERCENT [CORRELATION]``."""

    probability: float
    correlation: float = 0.0

    def __post_init__(self) -> None:
        _check_probability("probability", self.probability)
        _check_probability("correlation", self.correlation)


@dataclass(frozen=True)
class Reorder:
    """``reorder PERCENT [CORRELATION] [gap DISTANCE]``.

    netem: once ``gap − 1`` packets have been delayed, each further packet is sent immediately
    (bypassing delay and rate) with probability ``probability``; that resets the gap counter.
    ``gap = 1`` (tc's default) makes every packet a candidate.
    """

    probability: float
    correlation: float = 0.0
    gap: int = 1

    def __post_init__(self) -> None:
        _check_probability("reorder", self.probability)
        _check_probability("reorder correlation", self.correlation)
        if self.gap < 1:
            raise ValueError(f"gap: {self.gap!r} is not an integer >= 1")


@dataclass(frozen=True)
class Rate:
    """``rate RATE [PACKETOVERHEAD [CELLSIZE [CELLOVERHEAD]]]`` (netem ``packet_time_ns``).

    A packet of L payload bytes occupies the link for L'·8/rate_bit_s seconds with
    L' = L + packet_overhead, rounded up to whole cells of (cell_size + cell_overhead) bytes
    when a cell size is given.
    """

    rate_bit_s: float
    packet_overhead_bytes: int = 0
    cell_size_bytes: int = 0
    cell_overhead_bytes: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_bit_s) and self.rate_bit_s > 0.0):
            raise ValueError(f"rate: {self.rate_bit_s!r} bit/s is not a finite rate > 0")
        if self.cell_size_bytes < 0:
            raise ValueError(f"rate: cell size {self.cell_size_bytes} is negative")

    def packet_time_s(self, length_bytes: int) -> float:
        """Serialisation time of one packet, as netem's ``packet_time_ns``."""
        length = length_bytes + self.packet_overhead_bytes
        if self.cell_size_bytes > 0:
            cells = -(-length // self.cell_size_bytes)
            length = cells * (self.cell_size_bytes + self.cell_overhead_bytes)
        return max(0, length) * 8.0 / self.rate_bit_s


@dataclass(frozen=True)
class NetemSpec:
    """One netem qdisc configuration, the parsed form of a ``tc qdisc ... netem`` option string.

    All fields ``None`` means a clean link.  Build with :func:`parse_netem`; ``to_string()`` gives
    a canonical spec that parses back to an equal object.
    """

    delay: Delay | None = None
    loss: LossModel | None = None
    duplicate: Chance | None = None
    corrupt: Chance | None = None
    reorder: Reorder | None = None
    rate: Rate | None = None
    limit_packets: int = DEFAULT_LIMIT_PACKETS

    def __post_init__(self) -> None:
        if self.limit_packets < 0:
            raise ValueError(f"limit: {self.limit_packets!r} is not a packet count >= 0")
        if (
            self.reorder is not None
            and self.reorder.probability > 0.0
            and (self.delay is None or self.delay.delay_s == 0.0)
        ):
            raise ValueError("reorder: reordering not possible without specifying some delay")
        if (
            self.delay is not None
            and self.delay.distribution != "uniform"
            and self.delay.jitter_s == 0.0
        ):
            raise ValueError("distribution: specified but no latency and jitter values")

    @property
    def is_clean(self) -> bool:
        """True when the spec changes nothing (the in-process fast path)."""
        return self == NetemSpec(limit_packets=self.limit_packets)

    def to_string(self) -> str:
        """Canonical tc-netem string; ``parse_netem(s.to_string()) == s``."""
        parts: list[str] = []
        if self.limit_packets != DEFAULT_LIMIT_PACKETS:
            parts.append(f"limit {self.limit_packets}")
        d = self.delay
        if d is not None:
            parts.append(f"delay {_format_time(d.delay_s)}")
            if d.jitter_s > 0.0 or d.correlation > 0.0:
                parts.append(_format_time(d.jitter_s))
                if d.correlation > 0.0:
                    parts.append(_format_percent(d.correlation))
            if d.distribution != "uniform":
                parts.append(f"distribution {d.distribution}")
        loss = self.loss
        if isinstance(loss, RandomLoss):
            parts.append(f"loss random {_format_percent(loss.probability)}")
            if loss.correlation > 0.0:
                parts.append(_format_percent(loss.correlation))
        elif isinstance(loss, GilbertElliottLoss):
            parts.append(
                "loss gemodel "
                + " ".join(
                    _format_percent(v)
                    for v in (
                        loss.p_good_to_bad,
                        loss.p_bad_to_good,
                        loss.loss_in_bad,
                        loss.loss_in_good,
                    )
                )
            )
        elif isinstance(loss, FourStateLoss):
            parts.append(
                "loss state "
                + " ".join(
                    _format_percent(v) for v in (loss.p13, loss.p31, loss.p32, loss.p23, loss.p14)
                )
            )
        for keyword, chance in (("corrupt", self.corrupt), ("duplicate", self.duplicate)):
            if chance is not None:
                parts.append(f"{keyword} {_format_percent(chance.probability)}")
                if chance.correlation > 0.0:
                    parts.append(_format_percent(chance.correlation))
        if self.reorder is not None:
            parts.append(f"reorder {_format_percent(self.reorder.probability)}")
            if self.reorder.correlation > 0.0:
                parts.append(_format_percent(self.reorder.correlation))
            if self.reorder.gap != 1:
                parts.append(f"gap {self.reorder.gap}")
        r = self.rate
        if r is not None:
            parts.append(f"rate {_format_rate(r.rate_bit_s)}")
            extras = [r.packet_overhead_bytes, r.cell_size_bytes, r.cell_overhead_bytes]
            while extras and extras[-1] == 0:
                extras.pop()
            parts.extend(str(v) for v in extras)
        return " ".join(parts)


# --------------------------------------------------------------------------- formatting


def _shortest_decimal(value: float, scale: Decimal) -> str:
    """Shortest plain decimal s with ``float(Decimal(s) / scale) == value`` (exact round trip).

    Parsing divides the decimal literal exactly (``_EXACT``) and rounds once to binary, so the
    exact decimal expansion of ``value * scale`` always qualifies and the search terminates.
    """
    exact = _EXACT.multiply(Decimal(value), scale)
    if exact == 0:
        return "0"
    for digits in range(1, 40):
        candidate = Decimal(f"{exact:.{digits - 1}e}")
        if float(_EXACT.divide(candidate, scale)) == value:
            return f"{candidate.normalize():f}"
    return f"{exact.normalize():f}"


def _format_percent(value: float) -> str:
    return _shortest_decimal(value, Decimal(100)) + "%"


def _format_time(value_s: float) -> str:
    if value_s == 0.0:
        return "0ms"
    for unit, divisor in (("s", 1.0), ("ms", 1e3), ("us", 1e6), ("ns", 1e9)):
        if value_s * divisor >= 1.0 or unit == "ns":
            text = _shortest_decimal(value_s, Decimal(divisor))
            if len(text) <= 12 or unit == "ns":
                return text + unit
    return _shortest_decimal(value_s, Decimal(1)) + "s"  # pragma: no cover - ns always returns


def _format_rate(rate_bit_s: float) -> str:
    for unit, scale in (("gbit", 1e9), ("mbit", 1e6), ("kbit", 1e3)):
        if rate_bit_s >= scale and float(rate_bit_s / scale) * scale == rate_bit_s:
            scaled = rate_bit_s / scale
            if scaled == int(scaled):
                return f"{int(scaled)}{unit}"
    if rate_bit_s == int(rate_bit_s):
        return f"{int(rate_bit_s)}bit"
    return f"{rate_bit_s!r}bit"


# --------------------------------------------------------------------------- parsing


def _is_number(token: str) -> bool:
    """tc's NEXT_IS_NUMBER: the token starts with a digit (we also allow a leading '.')."""
    return bool(token) and (token[0].isdigit() or (token[0] == "." and token[1:2].isdigit()))


def _split_number(token: str) -> tuple[Decimal, str] | None:
    match = _NUMBER_RE.match(token)
    if match is None:
        return None
    return Decimal(match.group(0)), token[match.end() :]


def parse_percent(token: str, what: str) -> float:
    """``20%`` or ``20`` → 0.2 (tc's parse_percent); rejects values outside [0, 100] %."""
    split = _split_number(token)
    if split is None or split[1] not in ("", "%"):
        raise ValueError(f"{what}: {token!r} is not a percentage (e.g. 20% or 0.5%)")
    value = float(_EXACT.divide(split[0], Decimal(100)))
    if not (math.isfinite(value) and 0.0 <= value <= 1.0):
        raise ValueError(f"{what}: {token!r} is out of range, a percentage must be in [0%, 100%]")
    return value


def parse_time_s(token: str, what: str) -> float:
    """``100ms`` → 0.1 (tc's get_time64 units); a unit is required."""
    split = _split_number(token)
    if split is None:
        raise ValueError(f"{what}: {token!r} is not a time (e.g. 100ms, 1s, 500us)")
    value, unit = split
    if unit == "":
        raise ValueError(
            f"{what}: {token!r} needs a unit (s, ms, us or ns); tc would read it as microseconds"
        )
    divisor = _TIME_DIVISORS.get(unit.lower())
    if divisor is None:
        raise ValueError(f"{what}: {token!r} has an unknown time unit {unit!r}")
    seconds = float(_EXACT.divide(value, Decimal(divisor)))
    if not math.isfinite(seconds):
        raise ValueError(f"{what}: {token!r} is not finite")
    return seconds


def parse_rate_bit_s(token: str) -> float:
    """``1mbit`` → 1e6, ``64kbps`` → 512000 (kbps is kiloBYTES/s in tc); bare number = bit/s."""
    split = _split_number(token)
    if split is None:
        raise ValueError(f"rate: {token!r} is not a rate (e.g. 1mbit, 100kbit, 64kbps)")
    value, unit = split
    scale = 1.0 if unit == "" else _RATE_SCALES_BIT_S.get(unit.lower())
    if scale is None:
        raise ValueError(f"rate: {token!r} has an unknown rate unit {unit!r}")
    rate = float(_EXACT.multiply(value, Decimal(scale)))
    if not (math.isfinite(rate) and rate > 0.0):
        raise ValueError(f"rate: {token!r} must be a finite rate > 0")
    return rate


def _parse_int(token: str, what: str, *, signed: bool = False) -> int:
    pattern = r"-?[0-9]+" if signed else r"[0-9]+"
    if re.fullmatch(pattern, token) is None:
        kind = "an integer" if signed else "a non-negative integer"
        raise ValueError(f"{what}: {token!r} is not {kind}")
    return int(token)


class _Tokens:
    def __init__(self, spec: str) -> None:
        self.items = spec.split()
        self.index = 0

    def more(self) -> bool:
        return self.index < len(self.items)

    def next_is_number(self, *, signed: bool = False) -> bool:
        if not self.more():
            return False
        token = self.items[self.index]
        return _is_number(token) or (signed and token.startswith("-") and _is_number(token[1:]))

    def take(self, what: str) -> str:
        if not self.more():
            raise ValueError(f"{what}: missing argument at end of spec")
        token = self.items[self.index]
        self.index += 1
        return token


def _complement(p: float) -> float:
    """1 − p as iproute2 computes defaults, rounded once (so 5% gives exactly 0.95)."""
    return float(_EXACT.subtract(Decimal(1), Decimal(p)))


def _parse_loss(tokens: _Tokens) -> LossModel:
    first = tokens.take("loss")
    if first == "random" or _is_number(first):
        p = parse_percent(tokens.take("loss random") if first == "random" else first, "loss")
        corr = 0.0
        if tokens.next_is_number():
            corr = parse_percent(tokens.take("loss"), "loss correlation")
        return RandomLoss(p, corr)
    if first == "gemodel":
        p = parse_percent(tokens.take("loss gemodel p"), "loss gemodel p")
        values = [p, _complement(p), 1.0, 0.0]
        names = ("r", "1-h", "1-k")
        for i, name in enumerate(names, start=1):
            if not tokens.next_is_number():
                break
            values[i] = parse_percent(tokens.take(name), f"loss gemodel {name}")
        return GilbertElliottLoss(*values)
    if first == "state":
        p13 = parse_percent(tokens.take("loss state p13"), "loss state p13")
        values = [p13, _complement(p13), 0.0, 1.0, 0.0]
        for i, name in enumerate(("p31", "p32", "p23", "p14"), start=1):
            if not tokens.next_is_number():
                break
            values[i] = parse_percent(tokens.take(name), f"loss state {name}")
        return FourStateLoss(*values)
    if first == "trace":
        raise ValueError("loss: 'trace' loss files are not supported in-process")
    raise ValueError(
        f"loss: unknown loss model {first!r} (expected a percentage, random, gemodel or state)"
    )


def parse_netem(spec: str) -> NetemSpec:
    """Parse a tc-netem option string (``tc qdisc add ... netem <spec>``) into a NetemSpec.

    Raises ValueError naming the offending token, e.g. ``parse_netem("loss 120%")``.
    An empty string is a clean link.
    """
    tokens = _Tokens(spec)
    delay_s: float | None = None
    jitter_s = 0.0
    delay_corr = 0.0
    distribution: Distribution = "uniform"
    distribution_given = False
    loss: LossModel | None = None
    duplicate: Chance | None = None
    corrupt: Chance | None = None
    reorder_p: float | None = None
    reorder_corr = 0.0
    gap: int | None = None
    rate: Rate | None = None
    limit = DEFAULT_LIMIT_PACKETS
    seen: set[str] = set()

    def once(keyword: str) -> None:
        if keyword in seen:
            raise ValueError(f"{keyword}: given twice")
        seen.add(keyword)

    while tokens.more():
        keyword = tokens.take("spec")
        if keyword == "limit":
            once("limit")
            limit = _parse_int(tokens.take("limit"), "limit")
        elif keyword in ("delay", "latency"):
            once("delay")
            delay_s = parse_time_s(tokens.take("delay"), "delay")
            if tokens.next_is_number():
                jitter_s = parse_time_s(tokens.take("delay jitter"), "delay jitter")
                if tokens.next_is_number():
                    delay_corr = parse_percent(tokens.take("delay"), "delay correlation")
        elif keyword == "distribution":
            once("distribution")
            name = tokens.take("distribution")
            if name not in DISTRIBUTIONS:
                raise ValueError(f"distribution: {name!r} is not one of {', '.join(DISTRIBUTIONS)}")
            distribution = name
            distribution_given = True
        elif keyword in ("loss", "drop"):
            once("loss")
            loss = _parse_loss(tokens)
        elif keyword in ("duplicate", "corrupt"):
            once(keyword)
            p = parse_percent(tokens.take(keyword), keyword)
            corr = (
                parse_percent(tokens.take(keyword), f"{keyword} correlation")
                if tokens.next_is_number()
                else 0.0
            )
            if keyword == "duplicate":
                duplicate = Chance(p, corr)
            else:
                corrupt = Chance(p, corr)
        elif keyword == "reorder":
            once("reorder")
            reorder_p = parse_percent(tokens.take("reorder"), "reorder")
            if tokens.next_is_number():
                reorder_corr = parse_percent(tokens.take("reorder"), "reorder correlation")
        elif keyword == "gap":
            once("gap")
            gap = _parse_int(tokens.take("gap"), "gap")
            if gap < 1:
                raise ValueError(f"gap: {gap} must be >= 1")
        elif keyword == "rate":
            once("rate")
            rate_bit_s = parse_rate_bit_s(tokens.take("rate"))
            extras = [0, 0, 0]
            if tokens.next_is_number(signed=True):
                extras[0] = _parse_int(tokens.take("rate"), "rate packet overhead", signed=True)
                if tokens.next_is_number():
                    extras[1] = _parse_int(tokens.take("rate"), "rate cell size")
                    if tokens.next_is_number(signed=True):
                        extras[2] = _parse_int(
                            tokens.take("rate"), "rate cell overhead", signed=True
                        )
            rate = Rate(rate_bit_s, *extras)
        elif keyword in _UNSUPPORTED:
            raise ValueError(f"{keyword}: not supported in-process ({_UNSUPPORTED[keyword]})")
        else:
            raise ValueError(f"unknown netem option {keyword!r} in {spec!r}")

    if reorder_p is not None and reorder_p > 0.0 and not delay_s:
        raise ValueError("reorder: reordering not possible without specifying some delay")
    if gap is not None and not reorder_p:
        raise ValueError("gap: gap specified without reorder probability")
    if distribution_given and (not delay_s or jitter_s == 0.0):
        raise ValueError("distribution: specified but no latency and jitter values")
    delay = Delay(delay_s, jitter_s, delay_corr, distribution) if delay_s is not None else None
    reorder = (
        Reorder(reorder_p, reorder_corr, gap if gap is not None else 1)
        if reorder_p is not None
        else None
    )
    return NetemSpec(delay, loss, duplicate, corrupt, reorder, rate, limit)


# --------------------------------------------------------------------------- profiles


@dataclass(frozen=True)
class LinkOverride:
    """A per-directed-link spec; ``src``/``dst`` are agent ids or ``"*"``."""

    src: str
    dst: str
    spec: NetemSpec

    def matches(self, src: str, dst: str) -> bool:
        return self.src in ("*", src) and self.dst in ("*", dst)

    @property
    def specificity(self) -> int:
        return (self.src != "*") + (self.dst != "*")


@dataclass(frozen=True)
class Partition:
    """Groups of agents that cannot hear agents of other groups."""

    groups: tuple[tuple[str, ...], ...] = ()
    names: tuple[str, ...] = ()

    def group_of(self, agent: str) -> int | None:
        for index, group in enumerate(self.groups):
            if agent in group:
                return index
        return None

    def separates(self, src: str, dst: str) -> bool:
        """True when src and dst are in different groups (unlisted agents are never cut off)."""
        a, b = self.group_of(src), self.group_of(dst)
        return a is not None and b is not None and a != b


@dataclass(frozen=True)
class ProfilePhase:
    """The complete network state from ``at_s`` until the next phase."""

    at_s: float
    default: NetemSpec
    links: tuple[LinkOverride, ...] = ()
    partition: Partition = field(default_factory=Partition)

    def spec_for(self, src: str, dst: str) -> NetemSpec:
        """Most specific matching override (later wins ties), else the phase default."""
        best: LinkOverride | None = None
        for override in self.links:
            if override.matches(src, dst) and (
                best is None or override.specificity >= best.specificity
            ):
                best = override
        return best.spec if best is not None else self.default


@dataclass(frozen=True)
class NetemProfile:
    """A whole-network emulation profile: phase 0 (``at_s = -inf``) then the schedule."""

    phases: tuple[ProfilePhase, ...]
    source: str = "<memory>"
    description: str = ""

    def __post_init__(self) -> None:
        if not self.phases:
            raise ValueError(f"{self.source}: a profile needs at least one phase")
        times = [phase.at_s for phase in self.phases]
        if any(b <= a for a, b in itertools.pairwise(times)):
            raise ValueError(f"{self.source}: schedule at_s values must be strictly increasing")

    @classmethod
    def uniform(cls, spec: NetemSpec | str, source: str = "<memory>") -> NetemProfile:
        """Every link gets ``spec``, forever."""
        parsed = parse_netem(spec) if isinstance(spec, str) else spec
        return cls((ProfilePhase(-math.inf, parsed),), source)

    def phase_at(self, now_s: float) -> ProfilePhase:
        """The phase in force at ``now_s`` (t ≥ at_s of phase k uses phase k)."""
        current = self.phases[0]
        for phase in self.phases[1:]:
            if now_s >= phase.at_s:
                current = phase
            else:
                break
        return current


_TOP_KEYS = {"description", "default", "partition", "link", "schedule"}
_PHASE_KEYS = {"at_s", "default", "partition", "link"}
_LINK_KEYS = {"src", "dst", "spec"}


def _spec_field(value: object, where: str) -> NetemSpec:
    if not isinstance(value, str):
        raise ValueError(f"{where}: expected a tc-netem string, got {type(value).__name__}")
    try:
        return parse_netem(value)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None


def _agent_id(value: object, where: str, *, wildcard: bool) -> str:
    if not isinstance(value, str) or not value.strip():
        raise ValueError(f"{where}: expected a non-empty agent id string")
    if value == "*" and not wildcard:
        raise ValueError(f"{where}: '*' is not allowed here")
    return value


def _links_field(value: object, where: str) -> tuple[LinkOverride, ...]:
    if not isinstance(value, list):
        raise ValueError(f"{where}: expected an array of tables ([[link]])")
    out: list[LinkOverride] = []
    for index, item in enumerate(value):
        here = f"{where}[{index}]"
        if not isinstance(item, dict):
            raise ValueError(f"{here}: expected a table with src, dst, spec")
        unknown = set(item) - _LINK_KEYS
        if unknown:
            raise ValueError(f"{here}: unknown field(s) {sorted(unknown)}")
        for key in _LINK_KEYS:
            if key not in item:
                raise ValueError(f"{here}.{key}: missing")
        out.append(
            LinkOverride(
                _agent_id(item["src"], f"{here}.src", wildcard=True),
                _agent_id(item["dst"], f"{here}.dst", wildcard=True),
                _spec_field(item["spec"], f"{here}.spec"),
            )
        )
    return tuple(out)


def _partition_field(value: object, where: str) -> Partition:
    named: list[tuple[str, Sequence[object]]]
    if isinstance(value, dict):
        named = []
        for name, members in value.items():
            if not isinstance(members, list):
                raise ValueError(f"{where}.{name}: expected a list of agent ids")
            named.append((str(name), members))
    elif isinstance(value, list):
        named = []
        for index, members in enumerate(value):
            if not isinstance(members, list):
                raise ValueError(f"{where}[{index}]: expected a list of agent ids")
            named.append((f"group{index}", members))
    else:
        raise ValueError(f"{where}: expected a list of groups or a table of named groups")
    seen: dict[str, str] = {}
    groups: list[tuple[str, ...]] = []
    for name, members in named:
        group: list[str] = []
        for member in members:
            agent = _agent_id(member, f"{where}.{name}", wildcard=False)
            if agent in seen:
                raise ValueError(
                    f"{where}: agent {agent!r} is in two groups ({seen[agent]!r} and {name!r})"
                )
            seen[agent] = name
            group.append(agent)
        groups.append(tuple(group))
    return Partition(tuple(groups), tuple(name for name, _ in named))


def profile_from_mapping(data: Mapping[str, object], source: str = "<memory>") -> NetemProfile:
    """Validate a decoded profile mapping (the TOML format in the module docstring).

    Errors are ValueErrors of the form ``"<source>: <field path>: <problem>"``.
    """
    try:
        return _profile_from_mapping(data, source)
    except ValueError as exc:
        message = str(exc)
        if message.startswith(f"{source}:"):
            raise
        raise ValueError(f"{source}: {message}") from None


def _profile_from_mapping(data: Mapping[str, object], source: str) -> NetemProfile:
    if not isinstance(data, Mapping):
        raise ValueError("expected a table at the top level")
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise ValueError(f"unknown top-level field(s) {sorted(unknown)}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ValueError("description: expected a string")
    default = _spec_field(data.get("default", ""), "default")
    links = _links_field(data.get("link", []), "link")
    partition = (
        _partition_field(data["partition"], "partition") if "partition" in data else Partition()
    )
    phases = [ProfilePhase(-math.inf, default, links, partition)]
    schedule = data.get("schedule", [])
    if not isinstance(schedule, list):
        raise ValueError("schedule: expected an array of tables ([[schedule]])")
    previous_s = -math.inf
    for index, entry in enumerate(schedule):
        here = f"schedule[{index}]"
        if not isinstance(entry, dict):
            raise ValueError(f"{here}: expected a table")
        unknown = set(entry) - _PHASE_KEYS
        if unknown:
            raise ValueError(f"{here}: unknown field(s) {sorted(unknown)}")
        at_s = entry.get("at_s")
        if isinstance(at_s, bool) or not isinstance(at_s, int | float):
            raise ValueError(f"{here}.at_s: missing or not a number (seconds since run start)")
        at_s = float(at_s)
        if not (math.isfinite(at_s) and at_s >= 0.0):
            raise ValueError(f"{here}.at_s: {at_s!r} must be finite and >= 0")
        if at_s <= previous_s:
            raise ValueError(f"{here}.at_s: {at_s!r} is not after the previous phase")
        previous_s = at_s
        phases.append(
            ProfilePhase(
                at_s,
                _spec_field(entry["default"], f"{here}.default") if "default" in entry else default,
                _links_field(entry["link"], f"{here}.link") if "link" in entry else links,
                _partition_field(entry["partition"], f"{here}.partition")
                if "partition" in entry
                else partition,
            )
        )
    return NetemProfile(tuple(phases), source, description)


def load_profile(path: str | Path) -> NetemProfile:
    """Read and validate a netem profile TOML file; errors name the file and the field."""
    file = Path(path)
    try:
        text = file.read_text(encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"{file}: cannot read netem profile: {exc.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{file}: invalid TOML: {exc}") from None
    return profile_from_mapping(data, str(file))
