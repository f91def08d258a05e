/*
 * The body of one fused particle-filter frame, included by _native.c once per scalar type
 * with T (float or double), IT (the integer of T's size), NAME, EXP (exp of T), LOG and
 * WEIGHT_CUT defined: a template, in C.
 *
 * Reductions run on LANES-wide vectors (GCC/clang vector extensions: SIMD in every clone,
 * two SSE halves in the baseline one) and add their lanes in a fixed order at the end, so
 * every build gives the same bits; no fast-math flag (no reassociation, no FMA contraction:
 * setup.py passes -ffp-contract=off).
 */
typedef T FN(vec) __attribute__((vector_size(LANES * sizeof(T))));
typedef IT FN(ivec) __attribute__((vector_size(LANES * sizeof(T))));

static inline FN(vec) FN(load)(const T *p) {
    FN(vec) v;
    __builtin_memcpy(&v, p, sizeof v);
    return v;
}

static inline FN(vec) FN(splat)(T x) {
    FN(vec) v;
    for (int l = 0; l < LANES; ++l) v[l] = x;
    return v;
}

/* lane-wise max (x > m ? x : m, as a bit blend: C has no vector ?:) */
static inline FN(vec) FN(vmax)(FN(vec) m, FN(vec) x) {
    const FN(ivec) gt = x > m;
    return (FN(vec))((gt & (FN(ivec))x) | (~gt & (FN(ivec))m));
}

static inline T FN(hsum)(FN(vec) v) {
    T s = 0;
    for (int l = 0; l < LANES; ++l) s += v[l];
    return s;
}

KERNEL_ATTR static Py_ssize_t NAME(Py_ssize_t B, Py_ssize_t D, Py_ssize_t M, int stratified, const T *xprev, const T *eps,
                       const T *u, const T *lw_prev, const T *y, const uint8_t *use_in, T *out_x, T *out_w,
                       T *lw_out, T *mean, T *ess, uint8_t *need_out, T *center, T *step_ll, uint8_t *used_out,
                       T *pred, T *csum, Py_ssize_t *hist, int32_t *bin, double sqrt_q, double sqrt_qv,
                       double half_inv_r, double log_2pi_r, double threshold) {
    const T sq_q = (T)sqrt_q, sq_qv = (T)sqrt_qv, nh = (T)(-half_inv_r), fm = (T)M;
    const T inv_m = (T)(1.0 / (double)M), log_inv_m = (T)(-log((double)M));
    const Py_ssize_t mb = M - M % LANES; /* the blocked part of a row; the rest is a scalar tail */
    Py_ssize_t n_need = 0;
    for (Py_ssize_t j = 0; j < B; ++j) {
        const T *xp = xprev + j * D * M, *e = eps + j * D * M, *lp = lw_prev + j * M;
        T *xo = out_x + j * D * M, *wo = out_w + j * M, *lo = lw_out + j * M;
        T *p0 = pred, *p1 = pred + M;

        /* predict: position (+ velocity), velocity random walk */
        for (Py_ssize_t i = 0; i < 2 * M; ++i) pred[i] = xp[i] + sq_q * e[i];
        if (D == 4) {
            for (Py_ssize_t i = 0; i < 2 * M; ++i) pred[i] += xp[2 * M + i];
            for (Py_ssize_t i = 2 * M; i < 4 * M; ++i) pred[i] = xp[i] + sq_qv * e[i];
        }

        /* update: joint = lw - |x - y|^2 / (2 r), in lw_out */
        int use = use_in[j] != 0;
        if (use) {
            const T y0 = y[2 * j], y1 = y[2 * j + 1];
            for (Py_ssize_t i = 0; i < M; ++i) {
                const T d0 = p0[i] - y0, d1 = p1[i] - y1;
                lo[i] = lp[i] + nh * (d0 * d0 + d1 * d1);
            }
        } else {
            for (Py_ssize_t i = 0; i < M; ++i) lo[i] = lp[i];
        }
        T peak, log_norm;
        for (int pass = 0;; ++pass) {
            /* the peak ignores NaN; a NaN anywhere makes the total NaN, tested below */
            FN(vec) vm = FN(splat)(-INFINITY);
            for (Py_ssize_t i = 0; i < mb; i += LANES) vm = FN(vmax)(vm, FN(load)(lo + i));
            peak = -INFINITY;
            for (int l = 0; l < LANES; ++l) peak = vm[l] > peak ? vm[l] : peak;
            for (Py_ssize_t i = mb; i < M; ++i) peak = lo[i] > peak ? lo[i] : peak;

            /* w = exp(joint - peak), cut below WEIGHT_CUT; three passes (clamp, exp, cut), since
               gcc vectorises each of them but not one loop with a select in front of the exp */
            for (Py_ssize_t i = 0; i < M; ++i) {
                const T x = lo[i] - peak; /* <= 0 */
                wo[i] = x > WEIGHT_CUT ? x : WEIGHT_CUT;
            }
            for (Py_ssize_t i = 0; i < M; ++i) wo[i] = EXP(wo[i]);
            for (Py_ssize_t i = 0; i < M; ++i) wo[i] = lo[i] - peak < WEIGHT_CUT ? (T)0 : wo[i];
            FN(vec) vs = FN(splat)(0);
            for (Py_ssize_t i = 0; i < mb; i += LANES) vs += FN(load)(wo + i);
            T tot = FN(hsum)(vs);
            for (Py_ssize_t i = mb; i < M; ++i) tot += wo[i];
            if (pass == 0 && use && !(isfinite(peak) && tot == tot)) {
                /* no particle explains the observation (all -inf) or NaN: the torch path's "bad
                   row", which keeps the prior weights and counts as unobserved */
                use = 0;
                for (Py_ssize_t i = 0; i < M; ++i) lo[i] = lp[i];
                continue;
            }
            log_norm = LOG(tot) + peak;
            const T inv_tot = (T)1 / tot;
            for (Py_ssize_t i = 0; i < M; ++i) {
                wo[i] *= inv_tot;
                lo[i] -= log_norm;
            }
            break;
        }

        /* weighted mean and ESS = 1 / sum w^2 */
        FN(vec) v0 = FN(splat)(0), v1 = FN(splat)(0), v2 = FN(splat)(0);
        for (Py_ssize_t i = 0; i < mb; i += LANES) {
            const FN(vec) w = FN(load)(wo + i);
            v0 += FN(load)(p0 + i) * w;
            v1 += FN(load)(p1 + i) * w;
            v2 += w * w;
        }
        T m0 = FN(hsum)(v0), m1 = FN(hsum)(v1), s2 = FN(hsum)(v2);
        for (Py_ssize_t i = mb; i < M; ++i) {
            m0 += p0[i] * wo[i];
            m1 += p1[i] * wo[i];
            s2 += wo[i] * wo[i];
        }
        mean[2 * j] = m0;
        mean[2 * j + 1] = m1;
        const T es = (T)1 / s2;
        ess[j] = es;
        step_ll[j] = use ? log_norm - (T)log_2pi_r : (T)0;
        used_out[j] = (uint8_t)use;
        const int need = (double)es < threshold;
        need_out[j] = (uint8_t)need;

        /* resample where ESS < threshold; keep the particles otherwise */
        const T *xs = pred;
        if (need) {
            ++n_need;
            T run = 0;
            Py_ssize_t i4 = 0;
            for (; i4 + 4 <= M; i4 += 4) { /* unrolled: the loop's own overhead was most of its time */
                csum[i4] = run += wo[i4];
                csum[i4 + 1] = run += wo[i4 + 1];
                csum[i4 + 2] = run += wo[i4 + 2];
                csum[i4 + 3] = run += wo[i4 + 3];
            }
            for (; i4 < M; ++i4) csum[i4] = run += wo[i4];
            const T ctot = csum[M - 1];
            if (!stratified) {
                /* resampling._systematic_fast's histogram form, branch-free: particle i is copied
                   once per lattice position (u + k) / M below C_i and not below C_{i-1}. Four
                   interleaved histograms, since runs of particles in one bin (the many near-zero
                   weights) would otherwise chain every increment on the previous store. */
                const T uj = u[j];
                for (Py_ssize_t i = 0; i < 4 * (M + 1); ++i) hist[i] = 0;
                /* the bins first, in a loop that vectorises (u + M (total - C_i) / total >= 0, so
                   truncation is floor). A division, not a product with 1 / total: (total - 0) /
                   total is exactly 1, so a leading zero weight counts no position, and a product
                   could round to 1 - ulp and copy it */
                for (Py_ssize_t i = 0; i < M; ++i) {
                    /* clamped to [0, M] before the conversion (out of range is UB), so any value,
                       NaN included (it fails the first test), gives a bin in [0, M] */
                    T a = uj + fm * ((ctot - csum[i]) / ctot);
                    a = a > (T)0 ? a : (T)0;
                    a = a < fm ? a : fm;
                    bin[i] = (int32_t)M - (int32_t)a;
                }
                /* the last particle's bin is M (C_{M-1} = total: no position lies above it), which
                   keeps every running index below M; set, not computed, so that no value of u or
                   of the weights can take an index to M */
                bin[M - 1] = (int32_t)M;
                Py_ssize_t *h0 = hist, *h1 = hist + (M + 1), *h2 = hist + 2 * (M + 1), *h3 = hist + 3 * (M + 1);
                Py_ssize_t i = 0;
                for (; i + 4 <= M; i += 4) {
                    ++h0[bin[i]];
                    ++h1[bin[i + 1]];
                    ++h2[bin[i + 2]];
                    ++h3[bin[i + 3]];
                }
                for (; i < M; ++i) ++h0[bin[i]];
                for (Py_ssize_t k = 0; k < M; ++k) h0[k] += h1[k] + h2[k] + h3[k];
                /* the indices are the histogram's running sum (below M, see bin[M - 1]); copy the
                   particles as it runs */
                Py_ssize_t idx = 0;
                if (D == 2)
                    for (Py_ssize_t k = 0; k < M; ++k) {
                        idx += h0[k];
                        xo[k] = p0[idx];
                        xo[M + k] = p1[idx];
                    }
                else
                    for (Py_ssize_t k = 0; k < M; ++k) {
                        idx += h0[k];
                        xo[k] = p0[idx];
                        xo[M + k] = p1[idx];
                        xo[2 * M + k] = pred[2 * M + idx];
                        xo[3 * M + k] = pred[3 * M + idx];
                    }
            } else {
                /* resample_stratified's search: the first C_i above each position (u_k + k) / M,
                   never past the last positive weight */
                Py_ssize_t i = 0, last = 0;
                for (Py_ssize_t q = 0; q < M; ++q) last = wo[q] > 0 ? q : last;
                for (Py_ssize_t k = 0; k < M; ++k) {
                    const T pos = ((u[j * M + k] + (T)k) / fm) * ctot;
                    while (i < last && csum[i] <= pos) ++i;
                    for (Py_ssize_t c = 0; c < D; ++c) xo[c * M + k] = pred[c * M + i];
                }
            }
            for (Py_ssize_t i = 0; i < M; ++i) {
                wo[i] = inv_m;
                lo[i] = log_inv_m;
            }
            xs = xo;
        } else {
            for (Py_ssize_t i = 0; i < D * M; ++i) xo[i] = pred[i];
        }

        /* the particles' centre (the paper's EEC estimate) */
        FN(vec) vc0 = FN(splat)(0), vc1 = FN(splat)(0);
        for (Py_ssize_t i = 0; i < mb; i += LANES) {
            vc0 += FN(load)(xs + i);
            vc1 += FN(load)(xs + M + i);
        }
        T c0 = FN(hsum)(vc0), c1 = FN(hsum)(vc1);
        for (Py_ssize_t i = mb; i < M; ++i) {
            c0 += xs[i];
            c1 += xs[M + i];
        }
        center[2 * j] = c0 * inv_m;
        center[2 * j + 1] = c1 * inv_m;
    }
    return n_need;
}
