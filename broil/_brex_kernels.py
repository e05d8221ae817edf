"""B-REX's compiled inner loop (numba): every chain's Metropolis steps on the unit sphere.

Apart from ``broil.brex`` so that what only checks B-REX's settings (``broil brex``'s
parser, ``check_sampler_settings``) needs no numba; ``sample_posterior`` imports it.
"""

import math

import numba
import numpy as np

#: Robbins-Monro gain: after window j (0, 1, ...) log(step_size) moves by
#: ``ADAPT_GAIN / sqrt(j + 1) * (window acceptance - target_accept)``
ADAPT_GAIN = 2.0
#: the adapted step size is kept in [ADAPT_MIN_STEP, ADAPT_MAX_STEP] (a step of 100 already
#: makes the proposal practically uniform on the sphere)
ADAPT_MIN_STEP, ADAPT_MAX_STEP = 1e-10, 100.0


@numba.njit(cache=True, nogil=True)
def _softplus_sum(diffs_t, w, z):
    """sum_p log(1 + exp(-diffs[p] . w)), computed stably; ``diffs_t`` is diffs.T (k, P)
    and ``z`` (P,) scratch. Each dot product is summed over d in order, as a plain loop
    would, but the loop over pairs is innermost so that it vectorises."""
    k, n_pairs = diffs_t.shape
    for p in range(n_pairs):
        z[p] = 0.0
    for d in range(k):
        wd = w[d]
        for p in range(n_pairs):
            z[p] += diffs_t[d, p] * wd
    total = 0.0
    for p in range(n_pairs):
        zp = z[p]
        if zp > 0.0:
            total += math.log1p(math.exp(-zp))
        else:
            total += -zp + math.log1p(math.exp(zp))
    return total


@numba.njit(cache=True, nogil=True)
def _metropolis(rng, w, ll, diffs_t, step, t_start, t_end, burn_in, thin,
                samples, sample_ll, accepted, adapt, target_accept, window, window_accepted):
    """Advance every chain from step t_start to t_end (exclusive), in place.

    w (C, k) current states, ll (C,) their log-likelihoods, diffs_t (k, P) =
    beta*(Phi_j-Phi_i).T, step (C,) the proposal step sizes; kept draws (steps t >= burn_in
    with (t - burn_in) % thin == 0) go to samples (C, n, k) and sample_ll (C, n); accepted
    (C,) counts accepted proposals (with adapt, only those of steps t >= burn_in).

    With adapt, each burn-in window of ``window`` steps (the last one may be shorter)
    counts its acceptances in window_accepted (C,); at its end log(step) moves by
    ADAPT_GAIN / sqrt(j + 1) * (rate - target_accept) for window j. From burn_in on the
    step sizes are fixed.
    """
    n_chains, k = w.shape
    proposal = np.empty(k)
    z = np.empty(diffs_t.shape[1])
    log_lo, log_hi = math.log(ADAPT_MIN_STEP), math.log(ADAPT_MAX_STEP)
    for t in range(t_start, t_end):
        tuning = adapt and t < burn_in
        for c in range(n_chains):
            s = step[c]
            norm = 0.0
            for d in range(k):
                x = w[c, d] + s * rng.standard_normal()
                proposal[d] = x
                norm += x * x
            norm = math.sqrt(norm)
            for d in range(k):
                proposal[d] /= norm
            proposal_ll = -_softplus_sum(diffs_t, proposal, z)
            if math.log(rng.random()) < proposal_ll - ll[c]:
                for d in range(k):
                    w[c, d] = proposal[d]
                ll[c] = proposal_ll
                if tuning:
                    window_accepted[c] += 1
                else:
                    accepted[c] += 1
            if tuning and ((t + 1) % window == 0 or t + 1 == burn_in):
                j = t // window
                rate = window_accepted[c] / (t + 1 - j * window)
                log_step = math.log(s) + ADAPT_GAIN / math.sqrt(j + 1.0) * (rate - target_accept)
                step[c] = math.exp(min(max(log_step, log_lo), log_hi))
                window_accepted[c] = 0
            if t >= burn_in and (t - burn_in) % thin == 0:
                i = (t - burn_in) // thin
                for d in range(k):
                    samples[c, i, d] = w[c, d]
                sample_ll[c, i] = ll[c]
