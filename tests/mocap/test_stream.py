"""UDP live source: schema validation, drop accounting, dropout age, real-time replay, fuzzing."""

from __future__ import annotations

import json
import socket
import threading
import time
from collections import Counter

import numpy as np
import pytest

from wbc.errors import StreamError
from wbc.mocap import DROP_REASONS, JOINTS, Skeleton, UdpSkeletonSource, encode_frame, neutral_pose, replay

POS = neutral_pose().joint_positions[0]


@pytest.fixture
def source():
    src = UdpSkeletonSource(0, max_packet_bytes=4096)
    yield src
    src.close()


@pytest.fixture
def sender():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    yield s
    s.close()


def _send(sender: socket.socket, src: UdpSkeletonSource, data: bytes) -> None:
    sender.sendto(data, ("127.0.0.1", src.port))


def _drain(src: UdpSkeletonSource, expected: int, timeout: float = 2.0):
    newest = None
    deadline = time.monotonic() + timeout
    while src.stats["received"] < expected and time.monotonic() < deadline:
        f = src.poll()
        newest = f or newest
    return newest


def test_good_frames_and_newest_wins(source, sender) -> None:
    for seq in range(3):
        names = JOINTS if seq == 0 else None
        _send(sender, source, encode_frame(seq, 0.1 * seq, POS + seq, names))
    newest = _drain(source, 3)
    assert newest is not None and newest.seq == 2
    np.testing.assert_allclose(newest.positions, POS + 2, atol=1e-6)
    assert newest.names == JOINTS
    assert source.stats["good"] == 3 and source.dropped == 0
    sk = newest.to_skeleton()
    assert isinstance(sk, Skeleton) and sk.n_frames == 1
    assert source.poll() is None  # nothing new


def test_each_drop_reason(source, sender) -> None:
    good = json.loads(encode_frame(10, 1.0, POS, JOINTS))

    def msg(**kw) -> bytes:
        m = dict(good)
        m.update(kw)
        return json.dumps({k: v for k, v in m.items() if v is not ...}).encode()

    cases = [
        (encode_frame(10, 1.0, POS), "no_names"),  # names never sent yet
        (b"x" * 5000, "oversized"),
        (b"\xff\xfe\x00", "not_utf8"),
        (b'{"v": 1, "seq": ', "bad_json"),
        (b"[1, 2, 3]", "foreign"),
        (b'{"hello": "world"}', "foreign"),
        (msg(v=2), "bad_version"),
        (msg(seq=-1), "bad_schema"),
        (msg(seq=True), "bad_schema"),
        (msg(t="now"), "bad_schema"),
        (msg(positions=[[0, 0, "1"]] * 20), "bad_schema"),
        (msg(names=["pelvis"] * 20), "bad_names"),
        (msg(names=list(JOINTS[:-1]) + ["tail"]), "bad_names"),
        (msg(positions=[[0.0, 0.0, 0.0]] * 19), "bad_joint_count"),
        (msg().replace(b"0.95", b"NaN", 1), "non_finite"),
        (msg().replace(b"0.95", b"1e999", 1), "non_finite"),
        (msg(confidence=[2.0] * 20), "bad_schema"),
        (msg(positions=[[True, 0, 0]] + [[0, 0, 0]] * 19), "bad_schema"),  # a bool is not a number
        (msg(positions=[[[0], 0, 0]] + [[0, 0, 0]] * 19), "bad_schema"),
        (msg(positions=[[0, 0, 0, 0]] * 20), "bad_schema"),
        (msg(confidence=[1, None] + [1] * 18), "bad_schema"),
        # integers beyond float range (json parses them exactly): dropped, not an OverflowError
        (msg(positions=[[10**400, 0, 0]] + [[0, 0, 0]] * 19), "non_finite"),
        (msg(t=10**400), "non_finite"),
        (msg(confidence=[10**400] + [1] * 19), "non_finite"),
        (msg(), None),  # good, seq 10
        (msg(seq=9), "stale"),
        (msg(seq=10), "stale"),
        (msg(seq=11, names=...), None),  # names are remembered
    ]
    for data, reason in cases:
        before = source.stats
        _send(sender, source, data)
        _drain(source, before["received"] + 1)
        after = source.stats
        key = "good" if reason is None else reason
        assert after[key] == before[key] + 1, (data[:60], reason, after)
    assert source.stats["received"] == len(cases)


def test_poll_frames_returns_every_good_frame_in_order(source, sender) -> None:
    for seq in range(5):
        _send(sender, source, encode_frame(seq, 0.1 * seq, POS + seq, JOINTS if seq == 0 else None))
        _send(sender, source, b"junk")
    deadline = time.monotonic() + 2.0
    frames = []
    while len(frames) < 5 and time.monotonic() < deadline:
        frames += source.poll_frames()
    assert [f.seq for f in frames] == [0, 1, 2, 3, 4]
    assert all(a.recv_time <= b.recv_time for a, b in zip(frames, frames[1:], strict=False))
    np.testing.assert_allclose(frames[3].positions, POS + 3, atol=1e-6)
    assert source.latest is frames[-1] and source.stats["bad_json"] == 5


def test_age_of_last_frame_for_dropout() -> None:
    now = [100.0]
    with (
        UdpSkeletonSource(0, clock=lambda: now[0]) as src,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx,
    ):
        assert src.age_of_last_frame() == float("inf")
        tx.sendto(encode_frame(0, 0.0, POS, JOINTS), ("127.0.0.1", src.port))
        _drain(src, 1)
        now[0] = 100.25
        assert src.age_of_last_frame() == pytest.approx(0.25)
        assert src.age_of_last_frame(now=101.0) == pytest.approx(1.0)


def test_bind_error_is_stream_error() -> None:
    with UdpSkeletonSource(0) as a:
        with pytest.raises(StreamError, match=rf"cannot bind UDP 127.0.0.1:{a.port}"):
            UdpSkeletonSource(a.port)
    with pytest.raises(StreamError, match="max_packet_bytes"):
        UdpSkeletonSource(0, max_packet_bytes=10)


def test_replay_real_rate_and_loop() -> None:
    base = neutral_pose().joint_positions
    t = np.arange(30) / 100.0  # 0.3 s at 100 Hz
    pos = np.repeat(base, 30, axis=0)
    pos[:, :, 0] += t[:, None]
    sk = Skeleton(JOINTS, pos, t + 5.0, source="synthetic")
    arrivals: list[tuple[float, int, float]] = []
    with UdpSkeletonSource(0) as src:
        th = threading.Thread(target=replay, args=(sk, src.port), kwargs={"names_every": 10})
        t0 = time.monotonic()
        th.start()
        while th.is_alive() or src.stats["received"] < 30:
            f = src.poll()
            if f is not None:
                arrivals.append((f.recv_time - t0, f.seq, f.positions[0, 0]))
            if time.monotonic() - t0 > 3.0:
                break
            time.sleep(0.0005)
        th.join()
        assert src.stats["good"] == 30 and src.dropped == 0
    seqs = [a[1] for a in arrivals]
    assert seqs == sorted(seqs) and seqs[-1] == 29
    last = arrivals[-1][0]
    assert 0.28 < last < 1.0  # real rate (not faster), absolute deadlines; generous for loaded CI
    for at, seq, x in arrivals:
        assert at > t[seq] - 0.005
        assert x == pytest.approx(t[seq], abs=1e-6)

    stop = threading.Event()
    with UdpSkeletonSource(0) as src:
        th = threading.Thread(
            target=replay, args=(sk, src.port), kwargs={"rate_scale": 4.0, "loop": True, "stop_event": stop}
        )
        th.start()
        t0 = time.monotonic()
        while src.stats["good"] < 70 and time.monotonic() - t0 < 3.0:
            src.poll()
            time.sleep(0.001)
        stop.set()
        th.join(timeout=1.0)
        assert not th.is_alive()
        assert src.stats["good"] >= 70 and src.dropped == 0  # looped past the 30-frame clip
    with pytest.raises(StreamError, match="rate_scale"):
        replay(sk, 9, rate_scale=0.0)


def test_fuzz_ten_thousand_packets_all_accounted(sender) -> None:
    source = UdpSkeletonSource(0, max_packet_bytes=8192)
    rng = np.random.default_rng(1234)
    expected: Counter[str] = Counter()
    seq = 0
    names_known = False
    sent = 0
    kinds = [
        "good",
        "good_names",
        "random_bytes",
        "garbage_text",
        "truncated",
        "foreign",
        "version",
        "schema",
        "names",
        "count",
        "nonfinite",
        "oversized",
        "stale",
        "deep",
    ]
    for _ in range(10_000):
        kind = kinds[int(rng.integers(len(kinds)))]
        pos = POS + rng.normal(0, 0.01, POS.shape)
        if kind in ("good", "good_names"):
            with_names = kind == "good_names" or rng.random() < 0.1
            seq += int(rng.integers(1, 3))
            data = encode_frame(seq, seq * 0.01, pos, JOINTS if with_names else None)
            if with_names or names_known:
                names_known = True
                expected["good"] += 1
            else:
                expected["no_names"] += 1  # dropped; the source's last seq is unchanged
        elif kind == "random_bytes":
            n = int(rng.integers(1, 3000))
            data = b"\xff" + rng.integers(0, 256, n, dtype=np.uint8).tobytes()
            expected["not_utf8"] += 1
        elif kind == "garbage_text":
            n = int(rng.integers(0, 200))
            data = ("#" + "".join(chr(int(c)) for c in rng.integers(32, 127, n))).encode()
            expected["bad_json"] += 1
        elif kind == "truncated":
            full = encode_frame(seq + 1, 0.0, pos, JOINTS)
            data = full[: int(rng.integers(1, len(full) - 1))]
            expected["bad_json"] += 1
        elif kind == "foreign":
            data = json.dumps([None, 1, "x", {"hello": 1}, [1, 2], {"V": 1}][int(rng.integers(6))]).encode()
            expected["foreign"] += 1
        elif kind == "version":
            m = json.loads(encode_frame(seq + 1, 0.0, pos, JOINTS))
            m["v"] = [0, 2, "1", True, None, 1.5][int(rng.integers(6))]
            data = json.dumps(m).encode()
            expected["bad_version"] += 1
        elif kind == "schema":
            m = json.loads(encode_frame(seq + 1, 0.0, pos, JOINTS))
            k = int(rng.integers(6))
            if k == 0:
                m["seq"] = -3
            elif k == 1:
                m["seq"] = 1.5
            elif k == 2:
                del m["t"]
            elif k == 3:
                m["positions"][3] = [0.0, 1.0]
            elif k == 4:
                m["positions"][0][1] = "0.5"
            else:
                m["confidence"] = [0.5] * 19
            data = json.dumps(m).encode()
            expected["bad_schema"] += 1
        elif kind == "names":
            m = json.loads(encode_frame(seq + 1, 0.0, pos, JOINTS))
            m["names"] = [list(JOINTS[1:]), ["head"] * 20, list(JOINTS[:19]) + ["wing"], "pelvis"][
                int(rng.integers(4))
            ]
            data = json.dumps(m).encode()
            expected["bad_schema" if isinstance(m["names"], str) else "bad_names"] += 1
        elif kind == "count":
            data = encode_frame(seq + 1, 0.0, pos[: int(rng.integers(0, 20))], JOINTS)
            expected["bad_joint_count"] += 1
        elif kind == "nonfinite":
            text = encode_frame(seq + 1, 0.0, pos, JOINTS).decode()
            bad = ["NaN", "Infinity", "-Infinity", "1e999"][int(rng.integers(4))]
            i = text.index('"positions":[[') + len('"positions":[[')
            data = (text[:i] + bad + "," + text[i:].split(",", 1)[1]).encode()
            expected["non_finite"] += 1
        elif kind == "oversized":
            data = b" " * int(rng.integers(8193, 30000))
            expected["oversized"] += 1
        elif kind == "stale":
            if seq == 0 or not names_known:
                data = b"#"
                expected["bad_json"] += 1
            else:
                data = encode_frame(seq - int(rng.integers(0, 5)), 0.0, pos)
                expected["stale"] += 1
        else:  # deep nesting / a number with more digits than Python parses
            data = [b"[" * 8000, b'{"v":1,"seq":' + b"9" * 5000 + b"}"][int(rng.integers(2))]
            expected["bad_json"] += 1
        sender.sendto(data, ("127.0.0.1", source.port))
        sent += 1
        source.poll()  # drain after every datagram: the socket buffer can never overflow
    _drain(source, sent, timeout=5.0)
    st = source.stats
    source.close()
    assert st["received"] == sent == 10_000
    assert st["good"] + sum(st[r] for r in DROP_REASONS) == sent
    for reason in ("good",) + DROP_REASONS:
        assert st[reason] == expected[reason], (reason, st[reason], expected[reason])
    assert expected["good"] > 1000


def test_fileno_for_select(source, sender) -> None:
    import select

    assert select.select([source], [], [], 0.0)[0] == []
    _send(sender, source, encode_frame(0, 0.0, POS, JOINTS))
    assert select.select([source], [], [], 1.0)[0] == [source]  # readable: a datagram is waiting
    assert source.poll() is not None
    source.close()
    assert source.fileno() == -1
