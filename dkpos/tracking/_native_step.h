/*
 * The body of one fused particle-filter frame, included by _native.c once per scalar type
 * with T (float or double), NAME, EXP (exp of T), LOG and WEIGHT_CUT defined: a template, in C.
 *
 * The loops are written for gcc's auto-vectoriser without any fast-math flag: reductions
 * keep LANES independent partial results (summed in a fixed order at the end), so every
 * build, vectorised or not, gives the same bits (no reassociation, no FMA contraction:
 * setup.py passes -ffp-contract=off).
 */
KERNEL_ATTR static Py_ssize_t NAME(Py_ssize_t B, Py_ssize_t D, Py_ssize_t M, int stratified, const T *xprev, const T *eps,
                       const T *u, const T *lw_prev, const T *y, const uint8_t *use_in, T *out_x, T *out_w,
                       T *lw_out, T *mean, T *ess, uint8_t *need_out, T *center, T *step_ll, uint8_t *used_out,
                       T *pred, T *csum, Py_ssize_t *hist, double sqrt_q, double sqrt_qv,
                       double half_inv_r, double log_2pi_r, double threshold) {
    const T sq_q = (T)sqrt_q, sq_qv = (T)sqrt_qv, nh = (T)(-half_inv_r), fm = (T)M;
    const T inv_m = (T)(1.0 / (double)M), log_inv_m = (T)(-log((double)M));
    const Py_ssize_t mb = M - M % LANES; /* the blocked part of a row; the rest is a scalar tail */
    Py_ssize_t n_need = 0;
    for (Py_ssize_t j = 0; j < B; ++j) {
        const T *xp = xprev + j * D * M, *e = eps + j * D * M, *lp = lw_prev + j * M;
        T *xo = out_x + j * D * M, *wo = out_w + j * M, *lo = lw_out + j * M;
        T *p0 = pred, *p1 = pred + M;
        T acc[4][LANES];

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
            for (int l = 0; l < LANES; ++l) acc[0][l] = -INFINITY;
            for (Py_ssize_t i = 0; i < mb; i += LANES)
                for (int l = 0; l < LANES; ++l) acc[0][l] = lo[i + l] > acc[0][l] ? lo[i + l] : acc[0][l];
            peak = -INFINITY;
            for (int l = 0; l < LANES; ++l) peak = acc[0][l] > peak ? acc[0][l] : peak;
            for (Py_ssize_t i = mb; i < M; ++i) peak = lo[i] > peak ? lo[i] : peak;

            /* w = exp(joint - peak), cut below WEIGHT_CUT; three passes (clamp, exp, cut), since
               gcc vectorises each of them but not one loop with a select in front of the exp */
            for (Py_ssize_t i = 0; i < M; ++i) {
                const T x = lo[i] - peak; /* <= 0 */
                wo[i] = x > WEIGHT_CUT ? x : WEIGHT_CUT;
            }
            for (Py_ssize_t i = 0; i < M; ++i) wo[i] = EXP(wo[i]);
            for (Py_ssize_t i = 0; i < M; ++i) wo[i] = lo[i] - peak < WEIGHT_CUT ? (T)0 : wo[i];
            for (int l = 0; l < LANES; ++l) acc[0][l] = 0;
            for (Py_ssize_t i = 0; i < mb; i += LANES)
                for (int l = 0; l < LANES; ++l) acc[0][l] += wo[i + l];
            T tot = 0;
            for (int l = 0; l < LANES; ++l) tot += acc[0][l];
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
        for (int k = 0; k < 3; ++k)
            for (int l = 0; l < LANES; ++l) acc[k][l] = 0;
        for (Py_ssize_t i = 0; i < mb; i += LANES)
            for (int l = 0; l < LANES; ++l) {
                const T w = wo[i + l];
                acc[0][l] += p0[i + l] * w;
                acc[1][l] += p1[i + l] * w;
                acc[2][l] += w * w;
            }
        T m0 = 0, m1 = 0, s2 = 0;
        for (int l = 0; l < LANES; ++l) {
            m0 += acc[0][l];
            m1 += acc[1][l];
            s2 += acc[2][l];
        }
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
            Py_ssize_t last = 0;
            for (Py_ssize_t i = 0; i < M; ++i) {
                run += wo[i];
                csum[i] = run;
                last = wo[i] > 0 ? i : last;
            }
            const T ctot = csum[M - 1];
            if (!stratified) {
                /* resampling._systematic_fast's histogram form, branch-free: particle i is copied
                   once per lattice position (u + k) / M below C_i and not below C_{i-1}. Four
                   interleaved histograms, since runs of particles in one bin (the many near-zero
                   weights) would otherwise chain every increment on the previous store. */
                const T uj = u[j], inv_ctot = (T)1 / ctot;
                for (Py_ssize_t i = 0; i < 4 * (M + 1); ++i) hist[i] = 0;
                for (Py_ssize_t i = 0; i < M; ++i) {
                    /* u + M (total - C_i) / total >= 0, so truncation is floor */
                    Py_ssize_t above = (Py_ssize_t)(uj + fm * ((ctot - csum[i]) * inv_ctot));
                    above = above > M ? M : above;
                    hist[(i & 3) * (M + 1) + (M - above)] += 1;
                }
                /* the indices are the histogram's running sum; copy the particles as it runs */
                Py_ssize_t idx = 0;
                for (Py_ssize_t k = 0; k < M; ++k) {
                    idx += hist[k] + hist[M + 1 + k] + hist[2 * (M + 1) + k] + hist[3 * (M + 1) + k];
                    for (Py_ssize_t c = 0; c < D; ++c) xo[c * M + k] = pred[c * M + idx];
                }
            } else {
                /* resample_stratified's search: the first C_i above each position (u_k + k) / M */
                Py_ssize_t i = 0;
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
        for (int k = 0; k < 2; ++k)
            for (int l = 0; l < LANES; ++l) acc[k][l] = 0;
        for (Py_ssize_t i = 0; i < mb; i += LANES)
            for (int l = 0; l < LANES; ++l) {
                acc[0][l] += xs[i + l];
                acc[1][l] += xs[M + i + l];
            }
        T c0 = 0, c1 = 0;
        for (int l = 0; l < LANES; ++l) {
            c0 += acc[0][l];
            c1 += acc[1][l];
        }
        for (Py_ssize_t i = mb; i < M; ++i) {
            c0 += xs[i];
            c1 += xs[M + i];
        }
        center[2 * j] = c0 * inv_m;
        center[2 * j + 1] = c1 * inv_m;
    }
    return n_need;
}
