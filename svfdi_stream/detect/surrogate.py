"""Surrogate nominal data: many hours of the nominal recording's process, each a fresh realisation.

A linear plant under stationary ambient excitation gives a Gaussian output whose law is fixed by its
cross-spectral matrix S(f) (p × p); the features of this package are functions of output correlations
only. Running the monitor over tens of surrogate hours shows the tail of a statistic at rates one hour of
data cannot (1 false alarm per 24 h). Two generators:

- :func:`phase_surrogates` (Prichard & Theiler 1994): the Fourier transform F(f) of each nominal segment,
  every frequency turned by a random phase common to all channels, transformed back. It keeps every
  periodogram value of the segment, so every surrogate has the segment's mean feature exactly, and a
  lightly damped mode keeps the few periodogram bins it happened to have: a peak 2ζf wide spans
  2ζf·T bins of an hour (2.7 at 0.25 Hz, ζ 0.15 %), and the beating of those fixed amplitudes is a
  narrower law of the mode's envelope than a real hour's. Windows where a mode is weakly excited make the
  heavy tail of the subspace feature, so these surrogates were lighter-tailed than fresh hours
  (benchmarks/results/detection_carry.md).
- :func:`spectral_surrogates` (what the calibration uses): fresh Gaussian hours from a smoothed estimate
  Ŝ(f) = Σ_(|j|≤m) F(f+j) F(f+j)ᴴ / (2m+1) (a Daniell estimate, 2m+1 bins, 2(2m+1) degrees of freedom
  per bin): Z(f) = Σ_j F(f+j) ξ_j(f) / √(2m+1) with ξ_j independent standard complex normal has, given
  the recording, the covariance Ŝ(f) exactly (no per-bin factorisation is needed) and a fresh complex
  Gaussian law per bin, i.e. exponential periodogram values as in a real hour, so the mode envelopes, the
  hour's rms and its mean feature vary as they do between real hours. ``spectrum_error`` also scales each
  block of 2m+1 bins by an independent χ²_ν / ν gain (ν = 2(2m+1), mean 1): the error of Ŝ itself as a
  parametric bootstrap, so that the surrogate hours' means scatter about the nominal mean with the error
  of an hour's estimate of the spectrum as well as an hour's sampling. The smoothing widens a peak by
  2m bins (m = 1: ±1/T, 0.00056 Hz over an hour), which shortens the slowest mode's envelope correlation
  a little but keeps its marginal law.

What a surrogate does not hold: non-Gaussian or non-stationary behaviour of the real plant.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np
from scipy.fft import irfft, rfft

__all__ = ["phase_surrogates", "spectral_surrogates"]

SMOOTH_BINS = 1  # m: the smoothed spectrum averages 2m + 1 periodogram bins


def _spectra(segments: Sequence[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray, int]]:
    out = []
    for y in segments:
        y = np.asarray(y, float)
        mean = y.mean(axis=0)
        out.append((rfft(y - mean, axis=0), mean, y.shape[0]))
    return out


def phase_surrogates(segments: Sequence[np.ndarray], *, samples: int, seed: int) -> Iterator[np.ndarray]:
    """Phase-randomised surrogates of the nominal ``segments`` (n_i × p), cycling through them, until
    ``samples`` in total (see the module docstring).

    >>> rng = np.random.default_rng(0); y = rng.standard_normal((1000, 2)) @ [[1, 0.5], [0, 1]]
    >>> s = next(phase_surrogates([y], samples=1000, seed=1))
    >>> bool(np.allclose(np.abs(np.fft.rfft(s - s.mean(0), axis=0)), np.abs(np.fft.rfft(y - y.mean(0), axis=0))))
    True
    """
    rng = np.random.default_rng(seed)
    spectra = _spectra(segments)
    done, i = 0, 0
    while done < samples and spectra:
        F, mean, n = spectra[i % len(spectra)]
        phase = np.exp(2j * np.pi * rng.random(F.shape[0]))
        phase[0] = 1.0
        if n % 2 == 0:
            phase[-1] = 1.0  # the Nyquist bin stays real
        yield irfft(F * phase[:, None], n=n, axis=0) + mean
        done += n
        i += 1


def spectral_surrogates(segments: Sequence[np.ndarray], *, samples: int, seed: int, smooth: int = SMOOTH_BINS,
                        spectrum_error: bool = True) -> Iterator[np.ndarray]:
    """Fresh Gaussian realisations of each nominal segment's smoothed cross-spectrum (module docstring),
    cycling through the segments until ``samples`` in total; each has its segment's length and mean.

    >>> rng = np.random.default_rng(0); y = rng.standard_normal((4000, 2)) @ [[1, 0.5], [0, 1]]
    >>> s = np.vstack(list(spectral_surrogates([y], samples=40 * 4000, seed=1, spectrum_error=False)))
    >>> bool(np.allclose(np.cov(s.T), np.cov(y.T), atol=0.03))
    True
    """
    rng = np.random.default_rng(seed)
    m = int(smooth)
    width = 2 * m + 1
    spectra = _spectra(segments)
    done, i = 0, 0
    while done < samples and spectra:
        F, mean, n = spectra[i % len(spectra)]
        nb = F.shape[0]
        Z = np.zeros_like(F)
        for j in range(-m, m + 1):  # Σ_j F(f + j) ξ_j(f): covariance Σ_j F Fᴴ, the smoothed cross-spectrum
            xi = (rng.standard_normal(nb) + 1j * rng.standard_normal(nb)) / np.sqrt(2.0)
            Z += np.roll(F, j, axis=0) * xi[:, None]
        Z /= np.sqrt(width)
        if spectrum_error:
            g = rng.chisquare(2 * width, size=-(-nb // width)) / (2 * width)
            Z *= np.sqrt(np.repeat(g, width)[:nb])[:, None]
        Z[0] = 0.0  # the segment's mean is added back
        if n % 2 == 0:
            Z[-1] = Z[-1].real * np.sqrt(2.0)  # the Nyquist bin is real
        yield irfft(Z, n=n, axis=0) + mean
        done += n
        i += 1
