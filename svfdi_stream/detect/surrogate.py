"""Surrogate nominal data: many hours that share the nominal recording's second-order statistics.

A linear plant under stationary ambient excitation gives a Gaussian output whose law is fixed by its
cross-spectral matrix; the features of this package are functions of output correlations only. A
multichannel phase-randomised surrogate (Prichard & Theiler 1994: the Fourier transform of each nominal
segment, every frequency turned by a random phase common to all channels, transformed back) keeps every
channel's power spectrum and every cross-spectrum of the segment and draws new phases, i.e. a new
realisation of a Gaussian process with the nominal spectrum. Running the monitor over tens of such hours
shows the tail of a statistic at rates one hour of data cannot (1 false alarm per 24 h).

A surrogate with the recording's periodogram exactly would have the recording's mean feature exactly.
With ``fresh=True`` every bin (common to all channels) is also scaled by a random a²(f) ~ χ²₁ (mean 1,
variance 2), so that each surrogate hour's mean departs from the nominal mean, and the spread of those
departures stands for the error of the mean learned from one hour, which long accumulations meet
(:mod:`svfdi_stream.detect.calibration`). To first order an hour's mean feature is a linear functional
Σ_f c(f) I(f) of its periodogram, I(f) = S(f) u(f) with u ~ χ²₂/2 (variance 1, E u² = 2): the nominal
mean's error has the variance Σ c² S², a surrogate's departure Σ c I (a² - 1) the variance
2 Σ c² E[I²] = 4 Σ c² S². The law is kept at that conservative variance on purpose: on lightly damped
plants (0.15 % damping) the fresh hours' common offset from the nominal mean was larger still
(benchmarks/results/detection_carry.md). What a surrogate still does not hold: non-Gaussian or
non-stationary behaviour of the real plant, and an error of the mean that the nominal periodogram itself
carries.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np
from scipy.fft import irfft, rfft

__all__ = ["phase_surrogates"]


def phase_surrogates(segments: Sequence[np.ndarray], *, samples: int, seed: int,
                     fresh: bool = False) -> Iterator[np.ndarray]:
    """Surrogates of the nominal ``segments`` (n_i × p), cycling through them, until ``samples`` in total;
    ``fresh``: random amplitudes too (see the module docstring).

    >>> rng = np.random.default_rng(0); y = rng.standard_normal((1000, 2)) @ [[1, 0.5], [0, 1]]
    >>> s = next(phase_surrogates([y], samples=1000, seed=1))
    >>> bool(np.allclose(np.abs(np.fft.rfft(s - s.mean(0), axis=0)), np.abs(np.fft.rfft(y - y.mean(0), axis=0))))
    True
    """
    rng = np.random.default_rng(seed)
    spectra = []
    for y in segments:
        y = np.asarray(y, float)
        mean = y.mean(axis=0)
        spectra.append((rfft(y - mean, axis=0), mean, y.shape[0]))
    done, i = 0, 0
    while done < samples and spectra:
        F, mean, n = spectra[i % len(spectra)]
        phase = np.exp(2j * np.pi * rng.random(F.shape[0]))
        phase[0] = 1.0
        if n % 2 == 0:
            phase[-1] = 1.0  # the Nyquist bin stays real
        if fresh:
            phase = phase * np.abs(rng.standard_normal(F.shape[0]))
        yield irfft(F * phase[:, None], n=n, axis=0) + mean
        done += n
        i += 1
