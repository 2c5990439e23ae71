"""Audio for the recogniser: WAV files to 16 kHz mono 16-bit PCM, and which frames hold speech.

Pure functions on numpy arrays. Resampling is a windowed-sinc low-pass followed by linear
interpolation, which is plenty for speech recognition (espeak-ng writes 22.05 kHz, phones 44.1/48 kHz).
"""

from __future__ import annotations

import wave
from pathlib import Path

import numpy as np
import numpy.typing as npt

RATE_HZ = 16000
FRAME_S = 0.01  # pocketsphinx's frame rate is 100 frames per second
Pcm16 = npt.NDArray[np.int16]
Floats = npt.NDArray[np.float64]


def read_wav(path: str | Path) -> tuple[Floats, int]:
    """Samples in [-1, 1] (channels averaged) and the sample rate. 8/16/32-bit integer PCM."""
    with wave.open(str(path), "rb") as wav:
        channels, width, rate = wav.getnchannels(), wav.getsampwidth(), wav.getframerate()
        raw = wav.readframes(wav.getnframes())
    if width == 1:
        samples = (np.frombuffer(raw, np.uint8).astype(np.float64) - 128.0) / 128.0
    elif width == 2:
        samples = np.frombuffer(raw, "<i2").astype(np.float64) / 32768.0
    elif width == 4:
        samples = np.frombuffer(raw, "<i4").astype(np.float64) / 2147483648.0
    else:
        raise ValueError(f"{path}: {8 * width}-bit WAV is not supported")
    return samples.reshape(-1, channels).mean(axis=1), rate


def resample(samples: Floats, rate_in: int, rate_out: int) -> Floats:
    if rate_in == rate_out or samples.size == 0:
        return samples
    if rate_out < rate_in:
        samples = _low_pass(samples, cutoff=0.45 * rate_out / rate_in)
    n_out = round(samples.size * rate_out / rate_in)
    t_out = np.arange(n_out) * (rate_in / rate_out)
    return np.interp(t_out, np.arange(samples.size), samples)


def _low_pass(samples: Floats, cutoff: float, taps: int = 63) -> Floats:
    """cutoff as a fraction of the input sample rate."""
    n = np.arange(taps) - (taps - 1) / 2
    kernel = 2 * cutoff * np.sinc(2 * cutoff * n) * np.hamming(taps)
    return np.convolve(samples, kernel / kernel.sum(), mode="same")


def to_pcm16(samples: Floats, rate: int) -> Pcm16:
    """16 kHz mono 16-bit, what the US English acoustic model expects."""
    resampled = resample(samples, rate, RATE_HZ)
    return np.clip(np.round(resampled * 32767.0), -32768, 32767).astype(np.int16)


def load_pcm16(path: str | Path) -> Pcm16:
    samples, rate = read_wav(path)
    return to_pcm16(samples, rate)


def frame_energy_db(pcm: Pcm16) -> Floats:
    frame = round(RATE_HZ * FRAME_S)
    n = pcm.size // frame
    if n == 0:
        return np.zeros(0)
    frames = pcm[: n * frame].astype(np.float64).reshape(n, frame)
    return 10.0 * np.log10(np.mean(frames**2, axis=1) + 1.0)


def speech_mask(
    energy_db: Floats, *, dynamic_range_db: float = 30.0, above_floor_db: float = 10.0
) -> npt.NDArray[np.bool_]:
    """Frames loud enough to be speech: within dynamic_range_db of the loud frames and clearly above
    the noise floor (so that pure noise or silence has no speech at all)."""
    if energy_db.size == 0:
        return np.zeros(0, dtype=bool)
    loud = float(np.percentile(energy_db, 95))
    floor = float(np.percentile(energy_db, 10))
    if loud - floor < above_floor_db:
        return np.zeros(energy_db.size, dtype=bool)
    threshold = max(loud - dynamic_range_db, floor + above_floor_db)
    return energy_db > threshold


def unexplained_speech(mask: npt.NDArray[np.bool_], word_frames: list[tuple[int, int]]) -> float:
    """Share of the speech frames not covered by any recognised word (start, end frames inclusive)."""
    total = int(mask.sum())
    if total == 0:
        return 0.0
    covered = np.zeros(mask.size, dtype=bool)
    for start, end in word_frames:
        covered[max(start, 0) : end + 1] = True
    return float((mask & ~covered).sum()) / total
