/* The benchmark's C harness, compiled with the generated kernels into one library:
   timers that call a batch kernel (or copy its bytes, the bandwidth floor) many
   times from C, so that no Python runs between calls, straightforward
   hand-written loops for apply, compose and inverse to set beside the generated ones,
   and for one transform applied to n points, the loops that turn it into a matrix once. */
#define _POSIX_C_SOURCE 199309L
#include <stddef.h>
#include <stdint.h>
#include <string.h>
#include <time.h>

#include "spatialkernels.h"
#include "spatialkernels_batch.h"

typedef ptrdiff_t sg_i;
typedef void (*sg_fn)(void); /* any function; cast back to its type to call it */
/* A batch function's type by its number of operands (the ABI does not tell a const
   pointer from another): n, then a base and a stride per operand. */
#define SG_P void *, sg_i
typedef void (*sg_b2)(sg_i, SG_P, SG_P);
typedef void (*sg_b3)(sg_i, SG_P, SG_P, SG_P);
typedef void (*sg_b4)(sg_i, SG_P, SG_P, SG_P, SG_P);
typedef void (*sg_b5)(sg_i, SG_P, SG_P, SG_P, SG_P, SG_P);
typedef void (*sg_b6)(sg_i, SG_P, SG_P, SG_P, SG_P, SG_P, SG_P);
typedef void (*sg_b7)(sg_i, SG_P, SG_P, SG_P, SG_P, SG_P, SG_P, SG_P);
typedef void (*sg_b8)(sg_i, SG_P, SG_P, SG_P, SG_P, SG_P, SG_P, SG_P, SG_P);
#define SG_X(k) p[k], s[k]

static double sg_now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* Seconds for `calls` calls of a batch function with `nin` inputs and `nout` outputs
   (at most 8 operands in all: -1 for more). */
double sg_time_batch(sg_fn fn, int nin, int nout, sg_i n, void **p, const sg_i *s, long calls)
{
    double t0 = sg_now();
    for (long c = 0; c < calls; ++c) {
        switch (nin + nout) {
        case 2: ((sg_b2)fn)(n, SG_X(0), SG_X(1)); break;
        case 3: ((sg_b3)fn)(n, SG_X(0), SG_X(1), SG_X(2)); break;
        case 4: ((sg_b4)fn)(n, SG_X(0), SG_X(1), SG_X(2), SG_X(3)); break;
        case 5: ((sg_b5)fn)(n, SG_X(0), SG_X(1), SG_X(2), SG_X(3), SG_X(4)); break;
        case 6: ((sg_b6)fn)(n, SG_X(0), SG_X(1), SG_X(2), SG_X(3), SG_X(4), SG_X(5)); break;
        case 7:
            ((sg_b7)fn)(n, SG_X(0), SG_X(1), SG_X(2), SG_X(3), SG_X(4), SG_X(5), SG_X(6));
            break;
        case 8:
            ((sg_b8)fn)(n, SG_X(0), SG_X(1), SG_X(2), SG_X(3), SG_X(4), SG_X(5), SG_X(6),
                        SG_X(7));
            break;
        default: return -1.0;
        }
    }
    return sg_now() - t0;
}

typedef void (*sg_s2)(size_t, void *, void *);
typedef void (*sg_s3)(size_t, void *, void *, void *);
typedef void (*sg_s4)(size_t, void *, void *, void *, void *);
typedef void (*sg_s5)(size_t, void *, void *, void *, void *, void *);
typedef void (*sg_s6)(size_t, void *, void *, void *, void *, void *, void *);
typedef void (*sg_s7)(size_t, void *, void *, void *, void *, void *, void *, void *);
typedef void (*sg_s8)(size_t, void *, void *, void *, void *, void *, void *, void *, void *);

/* Seconds for `calls` calls of a structure-of-arrays function: n, then one base per
   operand (inputs, then outputs; each its components' rows, back to back); at most 8
   operands (-1 for more). */
double sg_time_soa(sg_fn fn, int ports, size_t n, void **p, long calls)
{
    double t0 = sg_now();
    for (long c = 0; c < calls; ++c) {
        switch (ports) {
        case 2: ((sg_s2)fn)(n, p[0], p[1]); break;
        case 3: ((sg_s3)fn)(n, p[0], p[1], p[2]); break;
        case 4: ((sg_s4)fn)(n, p[0], p[1], p[2], p[3]); break;
        case 5: ((sg_s5)fn)(n, p[0], p[1], p[2], p[3], p[4]); break;
        case 6: ((sg_s6)fn)(n, p[0], p[1], p[2], p[3], p[4], p[5]); break;
        case 7: ((sg_s7)fn)(n, p[0], p[1], p[2], p[3], p[4], p[5], p[6]); break;
        case 8: ((sg_s8)fn)(n, p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7]); break;
        default: return -1.0;
        }
    }
    return sg_now() - t0;
}

/* The same bytes copied by a plain loop of ordinary stores, as a kernel stores its
   outputs: glibc's memcpy switches to non-temporal stores for large copies, which
   skip reading the destination into the cache first; a kernel's stores do not. */
__attribute__((optimize("no-tree-loop-distribute-patterns")))
static void sg_store_copy(void *dst, const void *src, size_t nbytes)
{
    double *restrict d = dst;
    const double *restrict s = src;
    for (size_t i = 0; i < nbytes / 8; ++i) d[i] = s[i];
}

#ifdef __AVX__
#include <immintrin.h>
/* The same with 32-byte streaming (non-temporal) stores, which must be 32-byte aligned
   (the first values are copied one by one up to such an address), then a fence. */
static void sg_stream_copy(void *dst, const void *src, size_t nbytes)
{
    double *d = dst;
    const double *s = src;
    size_t i = 0, k = nbytes / 8;
    for (; i < k && (uintptr_t)(d + i) % 32; ++i) d[i] = s[i];
    for (; i + 4 <= k; i += 4) _mm256_stream_pd(d + i, _mm256_loadu_pd(s + i));
    for (; i < k; ++i) d[i] = s[i];
    _mm_sfence();
}
#endif

/* The bandwidth floor: read `nread` bytes of src and write `nwrite` bytes of dst,
   copying with memcpy (`stores` 0), ordinary stores (1) or streaming stores (2: AVX
   only, else -1 is returned). */
static uint64_t sg_sink;
double sg_time_floor(const void *src, size_t nread, void *dst, size_t nwrite, long calls,
                     int stores)
{
    double t0 = sg_now();
    for (long c = 0; c < calls; ++c) {
        size_t copied = nread < nwrite ? nread : nwrite;
        if (stores == 2) {
#ifdef __AVX__
            sg_stream_copy(dst, src, copied);
#else
            return -1.0;
#endif
        } else if (stores) {
            sg_store_copy(dst, src, copied);
        } else {
            memcpy(dst, src, copied);
        }
        const uint64_t *rest = (const uint64_t *)src + copied / 8;
        uint64_t x = 0;
        for (size_t i = 0; i < (nread - copied) / 8; ++i) x ^= rest[i];
        sg_sink ^= x;
        if (nwrite > copied) memset((char *)dst + copied, 0, nwrite - copied);
    }
    return sg_now() - t0;
}

/* ---- straightforward hand-written loops over contiguous (n, size) arrays ----
   Each sg_<kernel> maps one element; hand_<kernel> at the end loops it over n. */

/* n = o x a of a stored transform t = (o, a, p) */
static void sg_normal(const double *t, double *nrm)
{
    nrm[0] = t[1] * t[5] - t[2] * t[4];
    nrm[1] = t[2] * t[3] - t[0] * t[5];
    nrm[2] = t[0] * t[4] - t[1] * t[3];
}

static void sg_ht_apply(const double *t, const double *x, double *o)
{
    double nv[3];
    sg_normal(t, nv);
    o[0] = nv[0] * x[0] + t[0] * x[1] + t[3] * x[2] + t[6];
    o[1] = nv[1] * x[0] + t[1] * x[1] + t[4] * x[2] + t[7];
    o[2] = nv[2] * x[0] + t[2] * x[1] + t[5] * x[2] + t[8];
}

static void sg_ht_compose(const double *a, const double *b, double *o)
{
    double nv[3];
    sg_normal(a, nv);
    const double R[3][3] = {
        {nv[0], a[0], a[3]},
        {nv[1], a[1], a[4]},
        {nv[2], a[2], a[5]},
    };
    for (int r = 0; r < 3; ++r) {
        o[r] = R[r][0] * b[0] + R[r][1] * b[1] + R[r][2] * b[2];      /* R o_b */
        o[3 + r] = R[r][0] * b[3] + R[r][1] * b[4] + R[r][2] * b[5];  /* R a_b */
        o[6 + r] = R[r][0] * b[6] + R[r][1] * b[7] + R[r][2] * b[8] + a[6 + r];
    }
}

static void sg_ht_inverse(const double *t, double *o)
{
    double nv[3];
    sg_normal(t, nv);
    /* R^T = [n o a]^T: its o column is (n.y, o.y, a.y), its a column (n.z, o.z, a.z) */
    o[0] = nv[1]; o[1] = t[1]; o[2] = t[4];
    o[3] = nv[2]; o[4] = t[2]; o[5] = t[5];
    o[6] = -(nv[0] * t[6] + nv[1] * t[7] + nv[2] * t[8]);
    o[7] = -(t[0] * t[6] + t[1] * t[7] + t[2] * t[8]);
    o[8] = -(t[3] * t[6] + t[4] * t[7] + t[5] * t[8]);
}

/* q v q* for a unit q = (s, u): v + 2 s (u x v) + 2 u x (u x v) */
static void sg_rotate(const double *q, const double *v, double *o)
{
    const double cx = q[2] * v[2] - q[3] * v[1];
    const double cy = q[3] * v[0] - q[1] * v[2];
    const double cz = q[1] * v[1] - q[2] * v[0];
    const double dx = q[2] * cz - q[3] * cy;
    const double dy = q[3] * cx - q[1] * cz;
    const double dz = q[1] * cy - q[2] * cx;
    o[0] = v[0] + 2.0 * (q[0] * cx + dx);
    o[1] = v[1] + 2.0 * (q[0] * cy + dy);
    o[2] = v[2] + 2.0 * (q[0] * cz + dz);
}

static void sg_qv_apply(const double *t, const double *x, double *o)
{
    sg_rotate(t, x, o);
    o[0] += t[4]; o[1] += t[5]; o[2] += t[6];
}

static void sg_qv_compose(const double *a, const double *b, double *o)
{
    o[0] = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3];
    o[1] = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2];
    o[2] = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1];
    o[3] = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0];
    sg_rotate(a, b + 4, o + 4);
    o[4] += a[4]; o[5] += a[5]; o[6] += a[6];
}

static void sg_qv_inverse(const double *a, double *o)
{
    const double c[4] = {a[0], -a[1], -a[2], -a[3]};
    double p[3];
    sg_rotate(c, a + 4, p);
    o[0] = c[0]; o[1] = c[1]; o[2] = c[2]; o[3] = c[3];
    o[4] = -p[0]; o[5] = -p[1]; o[6] = -p[2];
}

/* hand_<kernel>: sg_<kernel> over n elements of na (nb) doubles in, no out; the
   arrays are contiguous, so the strides go unused. */
#define SG_HAND1(k, na, no)                                                                    \
    void hand_##k(sg_i n, const double *a, sg_i sa, double *o, sg_i so)                        \
    { (void)sa; (void)so; for (sg_i i = 0; i < n; ++i) sg_##k(a + (na) * i, o + (no) * i); }
#define SG_HAND2(k, na, nb, no)                                                                \
    void hand_##k(sg_i n, const double *a, sg_i sa, const double *b, sg_i sb, double *o,       \
                  sg_i so)                                                                     \
    { (void)sa; (void)sb; (void)so;                                                            \
      for (sg_i i = 0; i < n; ++i) sg_##k(a + (na) * i, b + (nb) * i, o + (no) * i); }

SG_HAND2(ht_apply, 9, 3, 3)
SG_HAND2(ht_compose, 9, 9, 9)
SG_HAND1(ht_inverse, 9, 9)
SG_HAND2(qv_apply, 7, 3, 3)
SG_HAND2(qv_compose, 7, 7, 7)
SG_HAND1(qv_inverse, 7, 7)

/* ---- one transform, n points: the transform turned into a 3x3 matrix once ----
   What a user writes by hand for a broadcast transform: R (and p) computed once,
   then out = R v + p per point, 9 mul and 9 add, over contiguous (n, 3) arrays. */
static void sg_apply_matrix(sg_i n, const double *R, const double *p, const double *v,
                            double *o)
{
    const double r00 = R[0], r01 = R[1], r02 = R[2], px = p[0];
    const double r10 = R[3], r11 = R[4], r12 = R[5], py = p[1];
    const double r20 = R[6], r21 = R[7], r22 = R[8], pz = p[2];
    for (sg_i i = 0; i < n; ++i) {
        const double *restrict x = v + 3 * i;
        double *restrict y = o + 3 * i;
        y[0] = r00 * x[0] + r01 * x[1] + r02 * x[2] + px;
        y[1] = r10 * x[0] + r11 * x[1] + r12 * x[2] + py;
        y[2] = r20 * x[0] + r21 * x[1] + r22 * x[2] + pz;
    }
}

/* T = (o, a, p) broadcast: R = [n o a] with n = o x a (6 mul, 3 add once). */
void hand_ht_apply_matrix(sg_i n, const double *t, sg_i st, const double *v, sg_i sv,
                          double *o, sg_i so)
{
    (void)st; (void)sv; (void)so;
    double nv[3];
    sg_normal(t, nv);
    const double R[9] = {nv[0], t[0], t[3], nv[1], t[1], t[4], nv[2], t[2], t[5]};
    sg_apply_matrix(n, R, t + 6, v, o);
}

/* T = (q, p) broadcast, q a unit quaternion: R(q) once, the textbook formula. */
void hand_qv_apply_matrix(sg_i n, const double *t, sg_i st, const double *v, sg_i sv,
                          double *o, sg_i so)
{
    (void)st; (void)sv; (void)so;
    const double s = t[0], x = t[1], y = t[2], z = t[3];
    const double R[9] = {
        1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - s * z), 2.0 * (x * z + s * y),
        2.0 * (x * y + s * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - s * x),
        2.0 * (x * z - s * y), 2.0 * (y * z + s * x), 1.0 - 2.0 * (x * x + y * y),
    };
    sg_apply_matrix(n, R, t + 4, v, o);
}

/* The same, the QV converted by the generated kernels first: ht_from_qv once, then
   ht_apply_batch with the HT broadcast (n = o x a once, 9 mul and 9 add per point),
   the route the cost model favours from 3 points on. */
void sg_qv_apply_via_ht(sg_i n, const double *t, sg_i st, const double *v, sg_i sv,
                        double *o, sg_i so)
{
    (void)st;
    double ht[9];
    spatialkernels_ht_from_qv(t, ht);
    spatialkernels_ht_apply_batch(n, ht, 0, v, sv, o, so);
}
