/*
 * dkpos.tracking._native: one particle-filter frame for B sequences, fused, on the CPU.
 *
 * The same arithmetic as dkpos.tracking.particle_filter._step_fast on the frames where
 * every sequence is tracked, there is no gate and resampling is systematic or stratified
 * (the paper's filter on every frame after the first): predict with the caller's process
 * noise, Gaussian log-likelihood update, normalisation, weighted mean, ESS, resampling where
 * ESS < threshold and the particles' centre. One pass over each sequence's M particles
 * instead of some thirty whole-batch tensor operations, so the working set stays in L1.
 *
 * The caller (particle_filter._step_native) hands contiguous tensors by address; the random
 * numbers come from the caller (torch's generator, in the filter's fixed draw order), so a
 * frame gives the torch path's result up to round-off. The addresses cannot be checked here:
 * particle_filter._check_native_buffers checks every buffer's dtype, layout, exact size and
 * overlap before the call, and the filter's state checks keep NaN and +inf weights out. The
 * kernel still never indexes out of its buffers whatever the values (a NaN weight total
 * makes every resampling index clamp into [0, M)), and refuses sizes its int32 bins and
 * scratch buffers cannot hold.
 *
 * Layout: particles component-major, (B, D, M); weights (B, M); y, mean, center (B, 2).
 * Sums run in T on LANES-wide vectors, their lanes added in a fixed order (so the sums, and
 * with them the rare resampling ties, differ from torch's by round-off only). Systematic
 * resampling is resampling._systematic_fast's branch-free histogram form (a comparison loop
 * mispredicts a branch per particle, which was most of this kernel's time in its first
 * version); stratified is resample_stratified's search ((u_k + k) / M scaled by the total,
 * counted against the cumulative sum, never past the last positive weight).
 */
#if defined(__GNUC__) && !defined(__clang__)
/* the template's vector helpers are static inline: the ABI note about returning vectors is moot */
#pragma GCC diagnostic ignored "-Wpsabi"
#endif
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>

/* Independent partial sums per reduction: wide enough for 8 floats (one AVX2 register). */
#define LANES 8

/* Vectorised kernels where gcc/clang can dispatch on the CPU at load time (ifunc); the
 * default clone is plain x86-64. With -ffp-contract=off both give the same bits. */
#if defined(__x86_64__) && defined(__GNUC__) && defined(__linux__)
#define KERNEL_ATTR __attribute__((target_clones("avx2", "default")))
#else
#define KERNEL_ATTR
#endif

/* exp for float on [-87.3, 88.3] (the caller clamps), branch-free so that the loop calling it
 * vectorises (libm's expf is a call per element): Cephes' expf, a Cody-Waite reduction by
 * ln 2 in two parts and a degree-5 polynomial, about 1 ulp. */
static inline float dk_expf(float x) {
    const float fx = x * 1.44269504088896341f + 0.5f;
    const float t = (float)(int32_t)fx;
    const float fn = t > fx ? t - 1.0f : t; /* floor(fx) */
    float r = x - fn * 0.693359375f;
    r = r - fn * -2.12194440e-4f;
    const float z = r * r;
    float p = 1.9875691500e-4f;
    p = p * r + 1.3981999507e-3f;
    p = p * r + 8.3334519073e-3f;
    p = p * r + 4.1665795894e-2f;
    p = p * r + 1.6666665459e-1f;
    p = p * r + 5.0000001201e-1f;
    p = p * z + r + 1.0f;
    const int32_t bits = ((int32_t)fn + 127) << 23; /* 2^n */
    float scale;
    __builtin_memcpy(&scale, &bits, sizeof scale);
    return p * scale;
}

#define CAT_(a, b) a##b
#define CAT(a, b) CAT_(a, b)
#define FN(x) CAT(NAME, CAT(_, x)) /* the template's helpers, one set per type */

/* Relative weights below exp(WEIGHT_CUT) are set to 0. In float, exp(-40) = 4e-18 cannot
 * change a sum of weights that is about 1, while anything below about exp(-87) would be
 * subnormal, and every later product with a subnormal costs a microcode assist (about 100x).
 * The torch path applies the same cut (particle_filter._WEIGHT_CUT). Double keeps them all. */

#define T float
#define IT int32_t
#define NAME step_f32
#define EXP dk_expf
#define LOG logf
#define WEIGHT_CUT (-40.0f)
#include "_native_step.h"
#undef T
#undef IT
#undef NAME
#undef EXP
#undef LOG
#undef WEIGHT_CUT

#define T double
#define IT int64_t
#define NAME step_f64
#define EXP exp
#define LOG log
#define WEIGHT_CUT (-INFINITY)
#include "_native_step.h"
#undef T
#undef IT
#undef NAME
#undef EXP
#undef LOG
#undef WEIGHT_CUT
#define ADDR(i, T) ((T *)(uintptr_t)addr[i])

static PyObject *native_step(PyObject *self, PyObject *args) {
    int is_double, stratified;
    Py_ssize_t B, D, M;
    unsigned long long addr[15];
    double sqrt_q, sqrt_qv, half_inv_r, log_2pi_r, threshold;
    if (!PyArg_ParseTuple(args, "pnnnp(KKKKKKKKKKKKKKK)ddddd", &is_double, &B, &D, &M, &stratified, &addr[0],
                          &addr[1], &addr[2], &addr[3], &addr[4], &addr[5], &addr[6], &addr[7], &addr[8], &addr[9],
                          &addr[10], &addr[11], &addr[12], &addr[13], &addr[14], &sqrt_q, &sqrt_qv, &half_inv_r,
                          &log_2pi_r, &threshold))
        return NULL;
    /* M bounds the int32 histogram bins (values up to M) and the scratch sizes below */
    if (B < 0 || M < 1 || M > INT32_MAX - 1 || (D != 2 && D != 4)) {
        PyErr_SetString(PyExc_ValueError, "_native.step: expected B >= 0, 1 <= M < 2^31 - 1 and D in (2, 4)");
        return NULL;
    }
    const size_t esize = is_double ? sizeof(double) : sizeof(float);
    void *pred = malloc((size_t)(D * M) * esize);
    void *csum = malloc((size_t)M * esize);
    Py_ssize_t *hist = malloc((size_t)(4 * M + 4) * sizeof(Py_ssize_t));
    int32_t *bin = malloc((size_t)M * sizeof(int32_t));
    if (!pred || !csum || !hist || !bin) {
        free(pred);
        free(csum);
        free(hist);
        free(bin);
        return PyErr_NoMemory();
    }
    Py_ssize_t n_need;
    Py_BEGIN_ALLOW_THREADS
    if (is_double)
        n_need = step_f64(B, D, M, stratified, ADDR(0, double), ADDR(1, double), ADDR(2, double), ADDR(3, double),
                          ADDR(4, double), ADDR(5, uint8_t), ADDR(6, double), ADDR(7, double), ADDR(8, double),
                          ADDR(9, double), ADDR(10, double), ADDR(11, uint8_t), ADDR(12, double), ADDR(13, double),
                          ADDR(14, uint8_t), (double *)pred, (double *)csum, hist, bin, sqrt_q, sqrt_qv, half_inv_r, log_2pi_r, threshold);
    else
        n_need = step_f32(B, D, M, stratified, ADDR(0, float), ADDR(1, float), ADDR(2, float), ADDR(3, float),
                          ADDR(4, float), ADDR(5, uint8_t), ADDR(6, float), ADDR(7, float), ADDR(8, float),
                          ADDR(9, float), ADDR(10, float), ADDR(11, uint8_t), ADDR(12, float), ADDR(13, float),
                          ADDR(14, uint8_t), (float *)pred, (float *)csum, hist, bin, sqrt_q, sqrt_qv, half_inv_r, log_2pi_r, threshold);
    Py_END_ALLOW_THREADS
    free(pred);
    free(csum);
    free(hist);
    free(bin);
    return PyLong_FromSsize_t(n_need);
}

static PyMethodDef methods[] = {
    {"step", native_step, METH_VARARGS,
     "step(is_double, B, D, M, stratified, (xprev, eps, u, lw_prev, y, use, out_x, out_w, lw_out, mean, ess, "
     "need, center, step_ll, used), sqrt_q, sqrt_qv, half_inv_r, log_2pi_r, threshold) -> rows resampled\n\n"
     "One fused particle-filter frame on contiguous CPU buffers given by address (see the C source)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_native", "Fused CPU particle-filter frame.", -1,
                                    methods};

PyMODINIT_FUNC PyInit__native(void) { return PyModule_Create(&module); }
