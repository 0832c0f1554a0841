/* test_select.c - fm__select_kth (libflowmotion/src/select.c, compiled into
 * this test: it is internal) against a full sort, on the inputs where a
 * radix selection could go wrong: sizes either side of the radix threshold,
 * every rank of small arrays, values clustered in one histogram bin (the
 * robust fits' residuals), all equal, negatives, signed zeros, infinities,
 * denormals, and arrays whose rank-k value shares its top 24 key bits with
 * many others (the second radix step); and fm__median_abs, the median of
 * |r| over the entries that are not NaN, against sorting those. */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

float fm__select_kth(float *a, size_t n, size_t k);
float fm__median_abs(const float *r, size_t n, float *scratch, size_t *nvalid);

static int cmpf(const void *x, const void *y)
{
    const float a = *(const float *)x, b = *(const float *)y;
    return a < b ? -1 : a > b;
}

static uint64_t state = 88172645463325252ull;
static uint64_t next(void)
{
    state ^= state << 13;
    state ^= state >> 7;
    state ^= state << 17;
    return state;
}
static double unif(void) { return (next() >> 11) * (1.0 / 9007199254740992.0); }

static int failures = 0, checks = 0;

/* select ranks of a (a copy each time) and compare with the sorted copy */
static void check(const char *what, const float *a, size_t n, size_t nranks)
{
    float *sorted = malloc(n * sizeof *sorted), *work = malloc(n * sizeof *work);
    memcpy(sorted, a, n * sizeof *a);
    qsort(sorted, n, sizeof *sorted, cmpf);
    for (size_t r = 0; r < nranks; ++r) {
        const size_t k = nranks >= n ? r : r == 0 ? 0 : r == 1 ? n - 1 : r == 2 ? n / 2
                                                                    : (size_t)(unif() * n);
        if (k >= n)
            continue;
        memcpy(work, a, n * sizeof *a);
        const float got = fm__select_kth(work, n, k);
        ++checks;
        /* equal as values (-0 and +0 compare equal, as the sort leaves them) */
        if (!(got == sorted[k])) {
            ++failures;
            fprintf(stderr, "FAIL %s: n %zu k %zu: got %.9g, sorted %.9g\n", what, n, k,
                    (double)got, (double)sorted[k]);
        }
    }
    free(sorted);
    free(work);
}

/* fm__median_abs(a) against the sorted |a| of its non-NaN entries */
static void check_median_abs(const char *what, const float *a, size_t n)
{
    float *v = malloc((n + 1) * sizeof *v), *scratch = malloc((n + 1) * sizeof *scratch);
    size_t nv = 0;
    for (size_t i = 0; i < n; ++i)
        if (a[i] == a[i])
            v[nv++] = fabsf(a[i]);
    qsort(v, nv, sizeof *v, cmpf);
    size_t got_n = (size_t)-1;
    const float got = fm__median_abs(a, n, scratch, &got_n);
    const float want = nv ? v[nv / 2] : 0.0f;
    ++checks;
    if (got_n != nv || !(got == want)) {
        ++failures;
        fprintf(stderr, "FAIL median_abs %s: n %zu: got %.9g of %zu, want %.9g of %zu\n", what,
                n, (double)got, got_n, (double)want, nv);
    }
    free(v);
    free(scratch);
}

int main(void)
{
    const size_t sizes[] = {1, 2, 3, 7, 100, 4095, 4096, 4097, 5000, 65536, 307200};
    float *a = malloc(307200 * sizeof *a);
    for (size_t si = 0; si < sizeof sizes / sizeof *sizes; ++si) {
        const size_t n = sizes[si];
        const size_t ranks = n <= 100 ? n : 12;
        for (size_t i = 0; i < n; ++i) /* residual-like: |N(0, 1e-3)| */
            a[i] = (float)fabs(1e-3 * sqrt(-2 * log(unif() + 1e-300)) * cos(6.283185 * unif()));
        check("half-normal", a, n, ranks);
        for (size_t i = 0; i < n; ++i) /* one histogram bin: [1, 1 + 2^-12) */
            a[i] = 1.0f + (float)(unif() * 0x1p-12);
        check("one bin", a, n, ranks);
        for (size_t i = 0; i < n; ++i) /* the top 24 key bits shared */
            a[i] = 1.0f + (float)((next() & 255) * 0x1p-23);
        check("24 bits shared", a, n, ranks);
        for (size_t i = 0; i < n; ++i)
            a[i] = 0.25f;
        check("all equal", a, n, ranks);
        for (size_t i = 0; i < n; ++i) { /* signs, zeros, infinities, denormals, wide range */
            const int c = (int)(next() % 8);
            a[i] = c == 0 ? 0.0f : c == 1 ? -0.0f : c == 2 ? INFINITY : c == 3 ? -INFINITY
                 : c == 4 ? 1e-42f * (float)unif() : c == 5 ? -(float)exp(60 * unif() - 30)
                 : (float)exp(60 * unif() - 30);
        }
        check("mixed", a, n, ranks);
        for (size_t i = 0; i < n; ++i) /* few distinct values */
            a[i] = (float)(next() % 3) - 1.0f;
        check("three values", a, n, ranks);
        for (size_t i = 0; i < n; ++i) { /* signed residuals, some NaN (invalid pixels) */
            const int c = (int)(next() % 10);
            a[i] = c == 0 ? NAN : c == 1 ? -NAN : c == 2 ? -INFINITY
                 : (float)(1e-3 * (unif() - 0.5) * (c == 3 ? 1e6 : 1.0));
        }
        check_median_abs("signed, NaN", a, n);
        for (size_t i = 0; i < n; ++i)
            a[i] = i % 2 ? NAN : -0.0f;
        check_median_abs("zeros and NaN", a, n);
        for (size_t i = 0; i < n; ++i)
            a[i] = NAN;
        check_median_abs("all NaN", a, n);
    }
    free(a);
    printf("test_select: %d of %d selections wrong\n", failures, checks);
    if (failures == 0)
        printf("test_select: all checks passed\n");
    return failures != 0;
}
