/* select.c - order statistics of the host layer: the k-th smallest of an
 * array of floats, for the medians of the robust fits (the residual scale
 * 1.4826 MAD, the least median of squares over tiles and constraints).
 * No plan, no OpenCL, no allocation; reentrant. Tested directly by
 * tests/c/test_select.c against a full sort. */
#include <stdint.h>
#include <string.h>

#include "internal.h"

/* Hoare's selection: the k-th smallest of a[0..n-1] (reorders a). */
static float hoare_select(float *a, size_t n, size_t k)
{
    size_t lo = 0, hi = n - 1;
    while (lo < hi) {
        const float pivot = a[lo + (hi - lo) / 2];
        size_t i = lo, j = hi;
        while (i <= j) {
            while (a[i] < pivot) ++i;
            while (a[j] > pivot) --j;
            if (i <= j) {
                const float t = a[i]; a[i] = a[j]; a[j] = t;
                ++i;
                if (j == 0) break;
                --j;
            }
        }
        if (k <= j) hi = j;
        else if (k >= i) lo = i;
        else break;
    }
    return a[k];
}

/* A float's bits as an unsigned key in the order of the values (negative
 * values' bits reversed, the sign bit set on the others). */
static uint32_t order_key(float x)
{
    uint32_t b;
    memcpy(&b, &x, sizeof b);
    return (b & 0x80000000u) ? ~b : b | 0x80000000u;
}

/* The bin of two summed histograms (h0 + h1) that holds rank k (which
 * exists: k is below their total), and in *below the count of the bins
 * before it. */
static uint32_t rank_bin(const uint32_t *h0, const uint32_t *h1, size_t k, size_t *below)
{
    size_t b = 0;
    uint32_t bin = 0;
    for (;; ++bin) {
        const size_t c = (size_t)h0[bin] + h1[bin];
        if (k < b + c)
            break;
        b += c;
    }
    *below = b;
    return bin;
}

/* k-th smallest of a[0..n-1], which holds no NaN (reorders a; the value is
 * that of a[k] after a full sort). Large arrays first go through radix
 * steps: a histogram of 12 bits of every value's order key, the bin that
 * holds rank k, that bin's values moved to the front; then Hoare's selection
 * on the few left. The robust fits take a median over every pixel at each
 * iteration (307,200 values at 640 x 480), where Hoare's selection alone was
 * half of a robust estimate's time: its data-dependent branches mispredict
 * about once per element, the histogram's loop does not branch. Two
 * histograms, alternating, keep clustered values (residuals fill few bins)
 * from serialising on one counter. */
float fm__select_kth(float *a, size_t n, size_t k)
{
    enum { BITS = 12, BINS = 1 << BITS };
    uint32_t h0[BINS], h1[BINS];
    for (int shift = 32 - BITS; n > 4096 && shift >= 0; shift -= BITS) {
        memset(h0, 0, sizeof h0);
        memset(h1, 0, sizeof h1);
        size_t i = 0;
        for (; i + 1 < n; i += 2) {
            ++h0[(order_key(a[i]) >> shift) & (BINS - 1)];
            ++h1[(order_key(a[i + 1]) >> shift) & (BINS - 1)];
        }
        if (i < n)
            ++h0[(order_key(a[i]) >> shift) & (BINS - 1)];
        size_t below;
        const uint32_t bin = rank_bin(h0, h1, k, &below);
        size_t m = 0;
        for (i = 0; i < n; ++i) {
            const float v = a[i];
            a[m] = v;
            m += ((order_key(v) >> shift) & (BINS - 1)) == bin;
        }
        n = m;
        k -= below;
    }
    return hoare_select(a, n, k);
}

/* The median of |r| over the entries of r that are not NaN: the
 * (nvalid / 2)-th smallest, as fm__select_kth of those |r| would give,
 * without first copying them all: the first radix step reads r itself (the
 * bits of |r| order as its values; NaN bits lie above infinity's), and only
 * the values of the bin holding the median go to scratch (n floats). */
float fm__median_abs(const float *r, size_t n, float *scratch, size_t *nvalid)
{
    enum { SHIFT = 19, BINS = 1 << (31 - SHIFT) };
    uint32_t h0[BINS], h1[BINS];
    memset(h0, 0, sizeof h0);
    memset(h1, 0, sizeof h1);
    size_t i = 0, nv = 0;
    for (; i + 1 < n; i += 2) {
        uint32_t a, b;
        memcpy(&a, r + i, sizeof a);
        memcpy(&b, r + i + 1, sizeof b);
        a &= 0x7fffffffu;
        b &= 0x7fffffffu;
        /* NaN: counted in no bin (its bin index is masked to 0 and undone) */
        const int na = a > 0x7f800000u, nb = b > 0x7f800000u;
        h0[na ? 0 : a >> SHIFT] += !na;
        h1[nb ? 0 : b >> SHIFT] += !nb;
        nv += (size_t)(!na + !nb);
    }
    if (i < n) {
        uint32_t a;
        memcpy(&a, r + i, sizeof a);
        a &= 0x7fffffffu;
        if (a <= 0x7f800000u) {
            ++h0[a >> SHIFT];
            ++nv;
        }
    }
    *nvalid = nv;
    if (nv == 0)
        return 0;
    const size_t k = nv / 2;
    size_t below;
    const uint32_t bin = rank_bin(h0, h1, k, &below);
    size_t m = 0;
    for (i = 0; i < n; ++i) {
        uint32_t a;
        memcpy(&a, r + i, sizeof a);
        a &= 0x7fffffffu;
        float v;
        memcpy(&v, &a, sizeof v);
        scratch[m] = v;
        m += a <= 0x7f800000u && (a >> SHIFT) == bin;
    }
    return fm__select_kth(scratch, m, k - below);
}
