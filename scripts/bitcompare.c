/* bitcompare.c - prints every result of the library, byte for byte (as a
 * hash per call), on a few seeded synthetic fields: every method plain,
 * robust with every loss, batched; depth, rotation given T, moments; for a
 * grid spacing of 8 and of 1, with and without a mask, and with invalid flow
 * pixels (NaN, infinite, beyond 1e9) instead of a mask; Horn-Schunck flow. Two builds whose
 * outputs are identical behave identically on these inputs. Used by the
 * redesign (docs/redesign.md): scripts/bitcompare.sh builds it against two
 * libraries and diffs the output. Not a test: it asserts nothing. */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "flowmotion.h"

static uint64_t fnv(const void *data, size_t n, uint64_t h)
{
    const unsigned char *b = data;
    for (size_t i = 0; i < n; ++i)
        h = (h ^ b[i]) * 1099511628211ull;
    return h;
}

static uint64_t rng = 88172645463325252ull;
static double urand(void)
{
    rng ^= rng << 13;
    rng ^= rng >> 7;
    rng ^= rng << 17;
    return (double)(rng >> 11) / 9007199254740992.0;
}

/* rigid motion (T, Omega) over random depth, Gaussian-ish noise, and a block
 * moving on its own ([BH] eq. 8) */
static void make_field(int w, int h, const fm_camera *c, const double T[3], const double om[3],
                       double noise, float *flow)
{
    for (int r = 0; r < h; ++r)
        for (int col = 0; col < w; ++col) {
            const double x = (col - c->cx) / c->fx, y = (r - c->cy) / c->fy;
            const double iz = 1.0 / (2.0 + 3.0 * urand());
            double u = iz * (-T[0] + x * T[2]) + om[0] * x * y - om[1] * (1 + x * x) + om[2] * y;
            double v = iz * (-T[1] + y * T[2]) + om[0] * (1 + y * y) - om[1] * x * y - om[2] * x;
            u = u * c->fx + noise * (urand() + urand() + urand() - 1.5);
            v = v * c->fy + noise * (urand() + urand() + urand() - 1.5);
            if (col > w / 2 && col < w / 2 + w / 6 && r > h / 3 && r < h / 3 + h / 5) {
                u += 1.5;
                v -= 0.7;
            }
            flow[2 * ((size_t)r * w + col)] = (float)u;
            flow[2 * ((size_t)r * w + col) + 1] = (float)v;
        }
}

static void report(const char *what, fm_status s, const fm_motion *m, const float *extra,
                   size_t nextra)
{
    uint64_t h = fnv(&s, sizeof s, 1469598103934665603ull);
    if (s == FM_OK && m)
        h = fnv(m, sizeof *m, h);
    if (s == FM_OK && extra)
        h = fnv(extra, nextra * sizeof(float), h);
    printf("%-40s | %3d %016llx", what, (int)s, (unsigned long long)h);
    if (s == FM_OK && m)
        printf(" T=(%.6f %.6f %.6f)", m->T[0], m->T[1], m->T[2]);
    printf("\n");
}

int main(void)
{
    fm_context *ctx;
    if (fm_context_create(NULL, &ctx) != FM_OK) {
        fprintf(stderr, "no context: %s\n", fm_last_error());
        return 1;
    }
    const int w = 96, h = 72;
    const fm_camera cam = {90.0, 92.0, 47.3, 35.1};
    const size_t npix = (size_t)w * h;
    float *flows = malloc(3 * npix * 2 * sizeof(float));
    float *bad = malloc(3 * npix * 2 * sizeof(float));
    uint8_t *masks = malloc(3 * npix);
    float *wts = malloc(npix * sizeof(float));
    float *depth = malloc(npix * sizeof(float));
    const double T[3][3] = {{0.3, -0.2, 0.93}, {0.9, 0.1, 0.2}, {0.0, 0.0, 1.0}};
    const double om[3][3] = {{0.002, -0.001, 0.003}, {0.0, 0.004, 0.0}, {0, 0, 0}};
    for (int f = 0; f < 3; ++f)
        make_field(w, h, &cam, T[f], om[f], 0.05, flows + f * npix * 2);
    /* a masked-out rectangle and 1% of the pixels at random */
    for (size_t i = 0; i < 3 * npix; ++i) {
        const int col = (int)(i % w), row = (int)(i / w % h);
        masks[i] = urand() > 0.01 && !(col < w / 5 && row > h / 2);
    }
    /* the same fields with 1% of the pixels invalid at random (NaN, infinite
     * or the .flo unknown marker 1e10, in u or v) and an invalid rectangle */
    memcpy(bad, flows, 3 * npix * 2 * sizeof(float));
    for (size_t i = 0; i < 3 * npix; ++i) {
        const int col = (int)(i % w), row = (int)(i / w % h);
        const double r = urand();
        const float v = r < 0.004 ? NAN : r < 0.007 ? INFINITY : 1e10f;
        if (r < 0.01 || (col > w - w / 6 && row < h / 4))
            bad[2 * i + (urand() < 0.5)] = v;
    }
    char what[96];
    for (int spacing = 8; spacing >= 1; spacing -= 7) {
        fm_options opt;
        fm_options_init(&opt);
        opt.spacing = spacing;
        fm_plan *plan;
        if (fm_plan_create(ctx, w, h, &cam, &opt, &plan) != FM_OK) {
            fprintf(stderr, "no plan: %s\n", fm_last_error());
            return 1;
        }
        for (int f = 0; f < 3; ++f)
            for (int mk = 0; mk < 3; ++mk) {
                /* mk 0: every pixel; 1: the mask; 2: invalid pixels, no mask */
                const float *fl = (mk == 2 ? bad : flows) + f * npix * 2;
                const uint8_t *ms = mk == 1 ? masks + f * npix : NULL;
                for (int id = 0; id <= 32; ++id) {
                    const char *name = fm_method_name((fm_method)id);
                    if (!name)
                        continue;
                    fm_motion m;
                    memset(&m, 0, sizeof m);
                    snprintf(what, sizeof what, "S%d f%d m%d %s", spacing, f, mk, name);
                    report(what, fm_plan_estimate(plan, (fm_method)id, fl, ms, &m), &m, NULL, 0);
                    for (int loss = 1; loss <= 3; ++loss) {
                        if (id == FM_METHOD_AUTO && loss != FM_ROBUST_TUKEY)
                            continue;
                        memset(&m, 0, sizeof m);
                        memset(wts, 0, npix * sizeof(float));
                        snprintf(what, sizeof what, "S%d f%d m%d %s robust%d", spacing, f, mk,
                                 name, loss);
                        report(what,
                               fm_plan_estimate_robust(plan, (fm_method)id, fl, ms,
                                                       (fm_robust)loss, &m, wts),
                               &m, wts, npix);
                    }
                }
                fm_motion m;
                memset(&m, 0, sizeof m);
                snprintf(what, sizeof what, "S%d f%d m%d rotation_given", spacing, f, mk);
                report(what, fm_plan_rotation_given(plan, fl, ms, T[f], &m), &m, NULL, 0);
                fm_motion mt;
                memset(&mt, 0, sizeof mt);
                memcpy(mt.T, T[f], sizeof mt.T);
                memcpy(mt.omega, om[f], sizeof mt.omega);
                snprintf(what, sizeof what, "S%d f%d m%d depth", spacing, f, mk);
                report(what, fm_plan_depth(plan, fl, ms, &mt, depth), NULL, depth, npix);
                fm_moments mo;
                memset(&mo, 0, sizeof mo);
                const fm_status s = fm_plan_moments(plan, fl, ms, &mo);
                snprintf(what, sizeof what, "S%d f%d m%d moments", spacing, f, mk);
                printf("%-40s | %3d %016llx\n", what, (int)s,
                       (unsigned long long)fnv(&mo, sizeof mo, 1469598103934665603ull));
            }
        for (int id = 0; id <= 32; ++id) {
            const char *name = fm_method_name((fm_method)id);
            if (!name || id == FM_METHOD_AUTO)
                continue;
            fm_motion out[3];
            memset(out, 0, sizeof out);
            size_t done = 0;
            snprintf(what, sizeof what, "S%d batch %s", spacing, name);
            const fm_status s = fm_plan_estimate_batch(plan, (fm_method)id, flows, 3, 0, masks, 0,
                                                       out, &done);
            report(what, s, NULL, NULL, 0);
            for (int j = 0; j < 3; ++j)
                report(name, s, out + j, NULL, 0);
        }
        fm_plan_destroy(plan);
    }
    /* Horn-Schunck: a smooth textured frame and its shifted, scaled copy, on
     * a small (fused SOR) and a larger (red-black SOR) frame, with and without
     * the Charbonnier terms and the median */
    for (int big = 0; big < 2; ++big)
        for (int robust = 0; robust < 2; ++robust) {
            const int fw = big ? 240 : 96, fh = big ? 160 : 72;
            const size_t fn = (size_t)fw * fh;
            float *f0 = malloc(fn * sizeof(float)), *f1 = malloc(fn * sizeof(float));
            float *fl = malloc(2 * fn * sizeof(float));
            for (int r = 0; r < fh; ++r)
                for (int col = 0; col < fw; ++col) {
                    const double x = col, y = r, xs = col - 1.3 - 0.01 * col, ys = r + 0.6;
                    f0[(size_t)r * fw + col] = (float)(sin(0.21 * x) * cos(0.17 * y) +
                                                       0.5 * sin(0.05 * x + 0.09 * y));
                    f1[(size_t)r * fw + col] = (float)(sin(0.21 * xs) * cos(0.17 * ys) +
                                                       0.5 * sin(0.05 * xs + 0.09 * ys));
                }
            fm_hs_options ho;
            fm_hs_options_init(&ho);
            if (robust) {
                ho.smooth_eps = 0.05;
                ho.data_eps = 0.02;
                ho.median = 3;
            }
            fm_flow_plan *fp;
            fm_status s = fm_flow_plan_create(ctx, fw, fh, &ho, &fp);
            if (s == FM_OK) {
                s = fm_flow_plan_run(fp, f0, f1, fl);
                fm_flow_plan_destroy(fp);
            }
            snprintf(what, sizeof what, "hs %dx%d robust%d", fw, fh, robust);
            report(what, s, NULL, fl, 2 * fn);
            free(f0);
            free(f1);
            free(fl);
        }
    fm_context_destroy(ctx);
    free(flows);
    free(bad);
    free(masks);
    free(wts);
    free(depth);
    return 0;
}
