#!/usr/bin/env python3
"""An independent check of a board (or board-sim) against SPEC §2, using only
the Python standard library: opens the port at 19200 8N1 raw, sends the
request frame, stamps every byte on CLOCK_MONOTONIC, and reports frame
validity, period and wire-time statistics.

usage: check_board.py <port> [seconds]
"""
import os, sys, termios, time, select, statistics

port = sys.argv[1]
secs = float(sys.argv[2]) if len(sys.argv) > 2 else 10.0
fd = os.open(port, os.O_RDWR | os.O_NOCTTY)
attr = termios.tcgetattr(fd)
attr[0] = 0; attr[1] = 0                                 # iflag, oflag: raw
attr[2] = termios.CS8 | termios.CREAD | termios.CLOCAL   # 8N1, no flow control
attr[3] = 0                                              # lflag: no echo, non-canonical
attr[4] = attr[5] = termios.B19200
attr[6][termios.VMIN] = 1; attr[6][termios.VTIME] = 0
termios.tcsetattr(fd, termios.TCSANOW, attr)
os.write(fd, bytes([0x02, 0x52, 20, (0x52 + 20) % 256, 0x03]))

stamps = []  # (t, byte)
end = time.clock_gettime(time.CLOCK_MONOTONIC) + secs
while True:
    now = time.clock_gettime(time.CLOCK_MONOTONIC)
    if now >= end: break
    r, _, _ = select.select([fd], [], [], end - now)
    if not r: break
    data = os.read(fd, 64)
    t = time.clock_gettime(time.CLOCK_MONOTONIC)
    stamps.extend((t, b) for b in data)
os.write(fd, bytes([0x02, 0x54, 20, (0x54 + 20) % 256, 0x03]))

frames, bad, i = [], 0, 0
while i + 11 <= len(stamps):
    fb = bytes(b for _, b in stamps[i:i + 11])
    codes = [(fb[1] << 8) | fb[2], (fb[3] << 8) | fb[4], (fb[5] << 8) | fb[6]]
    if fb[0] == 2 and fb[10] == 3 and sum(fb[1:9]) % 256 == fb[9] and max(codes) <= 1023:
        frames.append((stamps[i][0], stamps[i + 10][0], fb)); i += 11
    else:
        bad += 1; i += 1
if len(frames) < 3:
    print(f"only {len(frames)} valid frames"); sys.exit(1)
periods = [(b[1] - a[1]) * 1e3 for a, b in zip(frames, frames[1:])]
spread = [(f[1] - f[0]) * 1e3 for f in frames]
pwm = sorted(set(f[2][7] for f in frames)); rpm = [f[2][8] * 4 for f in frames]
print(f"valid frames {len(frames)}, invalid windows {bad}")
print(f"period ms: mean {statistics.mean(periods):.4f}  min {min(periods):.3f}  max {max(periods):.3f}  stdev {statistics.pstdev(periods):.3f}")
print(f"first-to-last byte ms: mean {statistics.mean(spread):.3f}  min {min(spread):.3f}  max {max(spread):.3f} (10 char times = 5.208)")
def pct(v, q): v = sorted(v); return v[min(len(v) - 1, int(q * len(v)))]
print(f"period ms percentiles: p1 {pct(periods,.01):.3f} p50 {pct(periods,.5):.3f} p99 {pct(periods,.99):.3f}; outside 20±1 ms: {sum(1 for p in periods if abs(p-20) > 1)}")
print(f"pwm bytes seen {pwm[:8]}{'...' if len(pwm) > 8 else ''} ({len(pwm)} distinct); rpm mean {statistics.mean(rpm):.0f}")
ok = abs(statistics.mean(periods) - 20) < 0.2 and min(periods) > 19 and max(periods) < 21 and len(pwm) > 1 and statistics.mean(rpm) > 0
print("PASS" if ok else "FAIL"); sys.exit(0 if ok else 1)
