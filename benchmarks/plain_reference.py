"""The plain reference of the localization benchmark: what a short numpy script does with the
two logs, without appmap.

    python benchmarks/plain_reference.py MAP.mcap QUERY.mcap OUT.csv

Reads both logs with rosbags, takes the Fourier signature of every frame's rows (the first 16
azimuthal harmonics of the grey panorama, as the papers' descriptor), finds each query's 3
nearest map frames by the moduli (unit vectors, one matrix product), and searches the heading
of each match densely (2048 angles) on the phases of harmonics 1-15. It writes the CSV
``appmap process QUERY --map MAP --matches OUT.csv`` writes (same header, same meaning). It
does what a first script would do: no unwarping (the frames of a panoramic log already are
panoramas), no illumination filter, no verification, nothing cached.
"""

import csv
import sys
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

HEADER = ["query_time_ns", "rank", "map_time_ns", "distance", "heading_deg"]


def frames(path):
    out = []
    with AnyReader([Path(path)], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        conns = [c for c in reader.connections if c.msgtype == "sensor_msgs/msg/Image"]
        for conn, t, raw in reader.messages(connections=conns):
            m = reader.deserialize(raw, conn.msgtype)
            img = np.frombuffer(m.data, np.uint8).reshape(m.height, m.width, -1)
            out.append((t, img.mean(axis=2) / 255))
    return out


def signature(images):
    return np.fft.rfft(np.stack(images), axis=2)[:, :, :16]


def main(map_log, query_log, out_csv):
    M = frames(map_log)
    Q = frames(query_log)
    FM = signature([i for _, i in M])
    FQ = signature([i for _, i in Q])
    a = np.abs(FM).reshape(len(M), -1)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.abs(FQ).reshape(len(Q), -1)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    d = (b**2).sum(1)[:, None] - 2 * b @ a.T + (a**2).sum(1)[None]
    top = np.argsort(d, 1)[:, :3]
    th = np.linspace(-np.pi, np.pi, 2048, endpoint=False)
    k = np.arange(1, 16)
    E = np.exp(-1j * np.outer(k, th))
    with open(out_csv, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(HEADER)
        for i in range(len(Q)):
            for r, j in enumerate(top[i], 1):
                cross = (FQ[i, :, 1:] * np.conj(FM[j, :, 1:])).sum(0)
                h = th[np.argmax((cross @ E).real)]
                w.writerow([Q[i][0], r, M[j][0], f"{np.sqrt(max(d[i, j], 0)):.6g}",
                            f"{np.degrees(h):.4f}"])


if __name__ == "__main__":
    main(*sys.argv[1:4])
