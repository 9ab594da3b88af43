"""Voice bench: how fast an urgent warning cuts in, and what the phrases and earcons sound like.

1. Preemption latency over real Zenoh: a voice process (espeak-ng, WAV output paced to real
   time) is speaking a long normal sentence; an urgent request arrives; we read, from the voice
   events, the time from the urgent request's stamp to its first audio sample written
   (``latency_ms`` of "started") and to the cut of the normal one ("interrupted"). Target:
   median and p99 under 100 ms with espeak-ng. Speech into an idle voice is the baseline.
2. espeak-ng alone: time from the call to the first audio chunk, in process.
3. Sound files a person can listen to, with their durations (wave module, cross-checked with
   ``soxi`` where sox is installed): the standard phrases in every language under
   ``results/voice/phrases/``, and the earcons under ``results/voice/earcons/`` with the beep
   period and pan measured back from the file.

Writes ``results/voice.json`` and ``results/voice.config.json``. Run:
``.venv/bin/python bench/voice.py [--trials 20]``. Timings on a shared 2-core machine are noisy.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import wave
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from schemas.messages import SpeechEvent, SpeechRequest  # noqa: E402
from services.voice import earcons as E  # noqa: E402
from services.voice.backends import EspeakBackend, PiperBackend, piper_available  # noqa: E402
from services.voice.phrases import LANGUAGES, standard_phrases  # noqa: E402
from wayguide.bus import BusConfig, ZenohBus  # noqa: E402
from wayguide.config import write_effective  # noqa: E402
from wayguide.node import header  # noqa: E402

TARGET_MS = 100.0
NORMAL_TEXT = ("You have walked twenty metres along the pavement. Keep going straight ahead, "
               "the next crossing is in about forty metres.")
URGENT_TEXT = "Stop. Step down ahead, one metre."
EARCON_CASES = [(2.5, -60.0), (1.5, 0.0), (1.0, 45.0), (0.7, 90.0), (0.3, -20.0)]
EARCON_SECONDS = 3.0


def pct(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    return float(np.percentile(np.asarray(values), q))


def summary(values: list[float]) -> dict:
    return {"n": len(values), "median_ms": round(pct(values, 50), 2), "p99_ms": round(pct(values, 99), 2),
            "max_ms": round(max(values), 2) if values else None}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wav_duration(path: Path) -> float:
    with wave.open(str(path)) as w:
        return w.getnframes() / w.getframerate()


def soxi_duration(path: Path) -> float | None:
    if shutil.which("soxi") is None:
        return None
    out = subprocess.run(["soxi", "-D", str(path)], capture_output=True, text=True, check=False)
    return float(out.stdout.strip()) if out.returncode == 0 and out.stdout.strip() else None


#: "Audible" for the onset measurement: 10 ms RMS above ~-40 dBFS.
AUDIBLE_RMS = 300.0


def audible_span_ms(samples: np.ndarray, sr: int) -> tuple[float, float]:
    """(leading silence, trailing silence) in ms: what a listener hears after the first sample."""
    x = samples.astype(np.float64)
    win = int(0.01 * sr)
    n = len(x) // win
    if n == 0:
        return 0.0, 0.0
    loud = np.sqrt((x[: n * win].reshape(n, win) ** 2).mean(axis=1)) > AUDIBLE_RMS
    if not loud.any():
        return len(x) / sr * 1000, 0.0
    return float(np.argmax(loud) * 10), float(np.argmax(loud[::-1]) * 10)


def write_wav(path: Path, samples: np.ndarray, sr: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    frames = samples if samples.ndim == 2 else samples.reshape(-1, 1)
    with wave.open(str(path), "wb") as w:
        w.setnchannels(frames.shape[1])
        w.setsampwidth(2)
        w.setframerate(sr)
        w.writeframes(frames.astype("<i2").tobytes())


# -- 1. preemption over Zenoh --------------------------------------------------------------------

class Events:
    def __init__(self, bus: ZenohBus) -> None:
        self.lock = threading.Lock()
        self.items: list[SpeechEvent] = []
        bus.subscribe("voice/event", self._on)

    def _on(self, _k, m: SpeechEvent) -> None:
        with self.lock:
            self.items.append(m)

    def wait(self, rid: str, kinds: tuple[str, ...], timeout_s: float = 15.0) -> SpeechEvent | None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            with self.lock:
                for m in self.items:
                    if m.request_id == rid and m.event in kinds:
                        return m
            time.sleep(0.002)
        return None


def preemption_bench(trials: int, out_dir: Path, backend: str = "espeak") -> dict:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    cmd = [sys.executable, "-m", "services.voice", "--listen", endpoint, "--backend", backend,
           "--output", "wav", "--output-dir", str(out_dir), "--watched", "", "--no-earcons",
           "--cooldown-s", "0"]
    env = dict(os.environ, WAYGUIDE_LOG_LEVEL="WARNING")
    proc = subprocess.Popen(cmd, cwd=REPO, env=env)
    bus = None
    try:
        for _ in range(100):
            try:
                bus = ZenohBus(BusConfig(connect=[endpoint]))
                break
            except Exception:  # the voice process is not listening yet
                time.sleep(0.2)
        if bus is None:
            raise SystemExit("bench: could not connect to the voice process")
        events = Events(bus)
        health = []
        bus.subscribe("voice/health", lambda k, m: health.append(m))
        end = time.monotonic() + 20
        while not health and time.monotonic() < end:
            time.sleep(0.05)
        rng = random.Random(0)

        def req(rid: str, text: str, priority: str) -> None:
            bus.publish("voice/request", SpeechRequest(header(0, "bench"), rid, text, priority, "bench",
                                                       rid, 10.0, None, None, "bench"))

        idle, urgent, cut, missed = [], [], [], 0
        for i in range(trials):
            req(f"n{i}", NORMAL_TEXT, "normal")
            st = events.wait(f"n{i}", ("started",))
            if st is None:
                missed += 1
                continue
            idle.append(st.latency_ms)
            time.sleep(rng.uniform(0.2, 0.8))  # somewhere inside the sentence
            req(f"u{i}", URGENT_TEXT, "urgent")
            ust = events.wait(f"u{i}", ("started",))
            intr = events.wait(f"n{i}", ("interrupted", "finished"))
            if ust is None or intr is None or intr.event != "interrupted":
                missed += 1
                continue
            urgent.append(ust.latency_ms)
            cut.append(intr.latency_ms)
            events.wait(f"u{i}", ("finished", "interrupted"))
        return {
            "backend": backend, "urgent_backend": "espeak", "trials": trials, "missed": missed,
            "urgent_preempting_normal_first_sample": summary(urgent),
            "urgent_cut_of_normal": summary(cut),
            "normal_into_idle_first_sample": summary(idle),
            "target_ms": TARGET_MS,
            "meets_target": bool(urgent) and pct(urgent, 50) < TARGET_MS and pct(urgent, 99) < TARGET_MS,
        }
    finally:
        if bus is not None:
            bus.close()
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()


# -- 2. espeak-ng alone --------------------------------------------------------------------------

def espeak_first_chunk(n: int) -> dict:
    backend = EspeakBackend()
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        syn = backend.start(URGENT_TEXT)
        for _chunk in syn:
            times.append((time.perf_counter() - t0) * 1000)
            syn.cancel()
            break
    return summary(times)


# -- 3. sound files ------------------------------------------------------------------------------

def phrase_files(root: Path) -> list[dict]:
    rows = []
    for code, lang in LANGUAGES.items():
        backend = EspeakBackend(lang.espeak_voice)
        for name, text in standard_phrases(code).items():
            t0 = time.perf_counter()
            audio, sr = backend.synthesize(text)
            synth_ms = (time.perf_counter() - t0) * 1000
            path = root / "phrases" / f"{code}-{name}.wav"
            write_wav(path, audio, sr)
            lead_ms, trail_ms = audible_span_ms(audio, sr)
            rows.append({"language": code, "name": name, "text": text, "file": str(path.relative_to(REPO)),
                         "duration_s": round(wav_duration(path), 3),
                         "soxi_duration_s": soxi_duration(path), "synth_ms": round(synth_ms, 1),
                         "leading_silence_ms": lead_ms, "trailing_silence_ms": trail_ms})
    return rows


def piper_bench(root: Path) -> dict | None:
    """The optional neural voice: load time, first chunk, and the English phrases to listen to."""
    if not piper_available():
        return None
    t0 = time.perf_counter()
    backend = PiperBackend()
    load_s = time.perf_counter() - t0
    first, rows = [], []
    for name, text in standard_phrases("en").items():
        t0 = time.perf_counter()
        syn = backend.start(text)
        chunks = []
        for chunk in syn:
            if not chunks:
                first.append((time.perf_counter() - t0) * 1000)
            chunks.append(chunk)
        total_ms = (time.perf_counter() - t0) * 1000
        path = root / "phrases" / f"en-piper-{name}.wav"
        write_wav(path, np.concatenate(chunks), syn.sample_rate)
        rows.append({"name": name, "text": text, "file": str(path.relative_to(REPO)),
                     "duration_s": round(wav_duration(path), 3), "synth_ms": round(total_ms, 1)})
    return {"load_s": round(load_s, 2), "first_chunk": summary(first), "phrases": rows}


def earcon_files(root: Path) -> list[dict]:
    rows = []
    for distance, bearing in EARCON_CASES:
        sig = E.hazard_pattern(distance, bearing, EARCON_SECONDS)
        path = root / "earcons" / f"hazard-{distance:.1f}m-{bearing:+.0f}deg.wav"
        pcm = E.to_int16(sig)
        write_wav(path, pcm, E.SAMPLE_RATE_HZ)
        with wave.open(str(path)) as w:  # listen back to the file, not to the array
            back = np.frombuffer(w.readframes(w.getnframes()), dtype="<i2").reshape(-1, w.getnchannels())
        a = E.analyse(back)
        intended = E.beep_period_s(distance)
        rows.append({"file": str(path.relative_to(REPO)), "distance_m": distance, "bearing_deg": bearing,
                     "intended_period_s": None if intended is None else round(intended, 3),
                     "measured_period_s": None if a.mean_period_s is None else round(a.mean_period_s, 3),
                     "beeps_per_s": None if not a.mean_period_s else round(1 / a.mean_period_s, 2),
                     "continuous": intended == 0.0,
                     "pan_measured": round(a.pan, 3), "pan_intended_lr_gains": [round(g, 3) for g in E.pan_gains(bearing)],
                     "duration_s": round(wav_duration(path), 3), "soxi_duration_s": soxi_duration(path)})
    motif = E.to_int16(E.unknown_motif())
    path = root / "earcons" / "crossing-cannot-judge.wav"
    write_wav(path, motif, E.SAMPLE_RATE_HZ)
    a = E.analyse(motif)
    rows.append({"file": str(path.relative_to(REPO)), "what": "crossing assistant cannot judge",
                 "notes_hz": list(E.UNKNOWN_NOTES_HZ), "pan_measured": round(a.pan, 3),
                 "duration_s": round(wav_duration(path), 3), "soxi_duration_s": soxi_duration(path)})
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=20, help="urgent-preempts-normal trials")
    ap.add_argument("--out", default=str(REPO / "results"), help="results folder")
    args = ap.parse_args(argv)
    results = Path(args.out)
    root = results / "voice"
    root.mkdir(parents=True, exist_ok=True)

    phrases = phrase_files(root)
    ears = earcon_files(root)
    first_chunk = espeak_first_chunk(30)
    piper = piper_bench(root)
    with tempfile.TemporaryDirectory() as tmp:
        pre = preemption_bench(args.trials, Path(tmp))
    pre_piper = None
    if piper is not None:  # normal speech by piper, urgent by espeak-ng: piper's inference competes for CPU
        with tempfile.TemporaryDirectory() as tmp:
            pre_piper = preemption_bench(max(5, args.trials // 2), Path(tmp), "piper")

    print("\nvoice: standard phrases (espeak-ng, en-us / de)")
    print(f"{'file':<52} {'dur s':>6} {'soxi s':>7} {'synth ms':>8} {'lead ms':>7}  text")
    for r in phrases:
        print(f"{r['file']:<52} {r['duration_s']:>6.2f} {r['soxi_duration_s'] or float('nan'):>7.2f} "
              f"{r['synth_ms']:>8.1f} {r['leading_silence_ms']:>7.0f}  {r['text']}")
    print("\nvoice: earcons (measured back from the files)")
    print(f"{'file':<52} {'period s':>8} {'measured':>8} {'pan':>6}")
    for r in ears:
        if "distance_m" in r:
            ip = "cont." if r["continuous"] else f"{r['intended_period_s']:.3f}"
            mp = "-" if r["measured_period_s"] is None else f"{r['measured_period_s']:.3f}"
            print(f"{r['file']:<52} {ip:>8} {mp:>8} {r['pan_measured']:>6.2f}")
        else:
            print(f"{r['file']:<52} {'motif':>8} {'-':>8} {r['pan_measured']:>6.2f}")
    print("\nvoice: latency (ms) to the first audio sample written; shared 2-core machine, noisy")
    print(f"{'what':<44} {'n':>3} {'median':>8} {'p99':>8} {'max':>8}")
    for name, s in [("espeak-ng call -> first chunk (in process)", first_chunk),
                    ("normal request -> first sample (idle voice)", pre["normal_into_idle_first_sample"]),
                    ("urgent request -> cut of the normal one", pre["urgent_cut_of_normal"]),
                    ("urgent request -> first sample (preempting)", pre["urgent_preempting_normal_first_sample"])]:
        print(f"{name:<44} {s['n']:>3} {s['median_ms']:>8.1f} {s['p99_ms']:>8.1f} {s['max_ms'] or float('nan'):>8.1f}")
    if pre_piper is not None:
        for name, s in [("piper normal -> first sample (idle voice)", pre_piper["normal_into_idle_first_sample"]),
                        ("urgent (espeak) preempting piper normal", pre_piper["urgent_preempting_normal_first_sample"])]:
            print(f"{name:<44} {s['n']:>3} {s['median_ms']:>8.1f} {s['p99_ms']:>8.1f} {s['max_ms'] or float('nan'):>8.1f}")
    if piper is not None:
        pf = piper["first_chunk"]
        print(f"{'piper (optional) call -> first chunk':<44} {pf['n']:>3} {pf['median_ms']:>8.1f} {pf['p99_ms']:>8.1f} "
              f"{pf['max_ms']:>8.1f}   (voice load {piper['load_s']} s)")
    print(f"target < {TARGET_MS:g} ms (median and p99): {'met' if pre['meets_target'] else 'NOT met'}"
          f"; missed trials: {pre['missed']}")

    out = {"bench": "voice", "machine": {"cpus": os.cpu_count(), "note": "shared with other workers; timings noisy"},
           "espeak_first_chunk": first_chunk, "piper": piper, "preemption": pre,
           "preemption_with_piper_normal": pre_piper, "phrases": phrases, "earcons": ears,
           "stamp": time.strftime("%Y-%m-%dT%H:%M:%S")}
    (results / "voice.json").write_text(json.dumps(out, indent=2) + "\n")
    write_effective(results / "voice.config.json", {"bench": {"trials": args.trials, "normal_text": NORMAL_TEXT,
                                                              "urgent_text": URGENT_TEXT, "backend": "espeak",
                                                              "output": "wav, real-time paced"}})
    print(f"\nwrote {results / 'voice.json'} and {root}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
