/* methods.c - the method table: every method's id, name, model, what it
 * needs and its solve, and the core of an estimate (fm__estimate_core,
 * fm__estimate_field) that fm_plan_estimate, its batches and the robust
 * path all call. The names and ids are the library's one list of methods
 * (Python reads them through fm_method_name / fm_method_from_name). */
#include <stdint.h>
#include <string.h>

#include "methods.h"
#include "passes.h"

/* adapters: the solves from the moments alone take no plan */
static fm_status solve_translation(fm_plan *p, fm_method id, const fm_moments *m, fm_motion *o)
{
    return fm__bh_translation(m, o);
}
static fm_status solve_rotation(fm_plan *p, fm_method id, const fm_moments *m, fm_motion *o)
{
    return fm__bh_rotation(m, o);
}
static fm_status solve_translation_wz(fm_plan *p, fm_method id, const fm_moments *m,
                                      fm_motion *o)
{
    return fm__bh_translation_wz(m, o);
}
static fm_status solve_translation_uv(fm_plan *p, fm_method id, const fm_moments *m,
                                      fm_motion *o)
{
    return fm__bh_translation_uv(m, o);
}
static fm_status solve_lagrange(fm_plan *p, fm_method id, const fm_moments *m, fm_motion *o)
{
    return fm__bh_lagrange(p, m, o);
}
static fm_status solve_general(fm_plan *p, fm_method id, const fm_moments *m, fm_motion *o)
{
    return fm__bh_general(p, m, o);
}
static fm_status solve_ml2(fm_plan *p, fm_method id, const fm_moments *m, fm_motion *o)
{
    return fm__bh_ml2(p, m, o);
}
static fm_status solve_subspace(fm_plan *p, fm_method id, const fm_moments *m, fm_motion *o)
{
    return fm__subspace(p, id, m, o);
}
static fm_status solve_auto(fm_plan *p, fm_method id, const fm_moments *m, fm_motion *o)
{
    return fm__auto(p, m, o, NULL);
}

#define TR FM_MODEL_TRANSLATION
#define GE FM_MODEL_GENERAL
#define FULL FM_NEEDS_FULL_MOMENTS
#define CONS FM_NEEDS_CONSTRAINTS
#define BATCH FM_BATCHABLE
#define IRLS FM_ROBUST_IRLS_DIRECT
#define NOCOV FM_COV_NONE
/* in the order of the ids (flowmotion.h) */
static const fm_method_info table[] = {
    /* [BH] section 3.3: G's smallest eigenvector (eq. 38-40) */
    {FM_METHOD_BH_TRANSLATION, "bh-translation", TR, BATCH | IRLS, solve_translation,
     FM_OBJ_MLAB_TRANSLATION},
    /* [BH] section 4: M Omega = n (eq. 66-70) */
    {FM_METHOD_BH_ROTATION, "bh-rotation", FM_MODEL_ROTATION, FULL | BATCH | IRLS,
     solve_rotation, FM_OBJ_ROTATION},
    /* [BH] section 3.4: the Lagrange per-point average (a pass of its own) */
    {FM_METHOD_BH_LAGRANGE, "bh-lagrange", TR, 0, solve_lagrange, FM_OBJ_MLAB_TRANSLATION},
    /* [BH] section 5: general motion from the moments (eq. 72-75) */
    {FM_METHOD_BH_GENERAL, "bh-general", GE, FULL | BATCH | IRLS, solve_general, FM_OBJ_MLAB},
    /* [BH] ML_2 (eq. 17) from the bh-general start: given-T passes */
    {FM_METHOD_BH_ML2, "bh-ml2", GE, FULL, solve_ml2, NOCOV}, /* its own (general.c) */
    /* [BH] section 3.3's variants with W or (U, V) fixed */
    {FM_METHOD_BH_TRANSLATION_WZ, "bh-translation-wz", TR, BATCH, solve_translation_wz,
     FM_OBJ_MLAB_TRANSLATION},
    {FM_METHOD_BH_TRANSLATION_UV, "bh-translation-uv", TR, BATCH, solve_translation_uv,
     FM_OBJ_MLAB_TRANSLATION},
    /* [EB] section 2: the constraint methods (their covariance is filled at
     * the constraint level, subspace.c) */
    {FM_METHOD_SUBSPACE_BIASED, "subspace-biased", GE, FULL | CONS, solve_subspace, NOCOV},
    {FM_METHOD_SUBSPACE_DITHERED, "subspace-dithered", GE, FULL | CONS, solve_subspace, NOCOV},
    {FM_METHOD_SUBSPACE_UNBIASED, "subspace-unbiased", GE, FULL | CONS, solve_subspace, NOCOV},
    {FM_METHOD_SUBSPACE_WHITENED, "subspace-whitened", GE, FULL | CONS, solve_subspace, NOCOV},
    {FM_METHOD_SUBSPACE_OPTIMIZED, "subspace-optimized", GE, FULL | CONS, solve_subspace,
     NOCOV},
    /* auto.c: the model is its choice; robust by construction */
    {FM_METHOD_AUTO, "auto", FM_MODEL_NONE, FULL, solve_auto, NOCOV},
};
#define NMETHODS (sizeof table / sizeof table[0])

const fm_method_info *fm__method_info(fm_method method)
{
    for (size_t i = 0; i < NMETHODS; ++i)
        if (table[i].id == method)
            return &table[i];
    return NULL;
}

const char *fm_method_name(fm_method method)
{
    const fm_method_info *mi = fm__method_info(method);
    return mi ? mi->name : NULL;
}

const char *fm_model_name(fm_model model)
{
    switch (model) {
    case FM_MODEL_NONE: return "none";
    case FM_MODEL_ROTATION: return "rotation";
    case FM_MODEL_TRANSLATION: return "translation";
    case FM_MODEL_GENERAL: return "general";
    }
    return NULL;
}

fm_model fm__method_model(fm_method m)
{
    const fm_method_info *mi = fm__method_info(m);
    return mi ? mi->model : FM_MODEL_GENERAL;
}

fm_status fm_method_from_name(const char *name, fm_method *out)
{
    if (!name || !out)
        return fm__fail(FM_ERR_NULL_ARGUMENT, "fm_method_from_name: %s is NULL",
                        !name ? "name" : "out");
    for (size_t i = 0; i < NMETHODS; ++i)
        if (strcmp(table[i].name, name) == 0) {
            *out = table[i].id;
            return FM_OK;
        }
    char list[512] = "";
    for (size_t i = 0; i < NMETHODS; ++i) {
        strncat(list, i ? ", " : "", sizeof list - strlen(list) - 1);
        strncat(list, table[i].name, sizeof list - strlen(list) - 1);
    }
    return fm__fail(FM_ERR_UNKNOWN_METHOD, "unknown method \"%.64s\"; known methods: %s", name,
                    list);
}

fm_status fm__estimate_core(fm_plan *plan, const fm_method_info *mi, const fm_moments *m,
                            fm_motion *out)
{
    memset(out, 0, sizeof *out);
    out->method = mi->id;
    out->model = mi->model;
    out->n_valid = m->n_valid;
    if (m->n_valid == 0)
        return fm__fail(FM_ERR_NO_VALID_PIXELS,
                        "no valid pixel among %d x %d: every pixel is masked out, NaN, "
                        "infinite or beyond 1e9 (the .flo unknown marker)",
                        (int)plan->width, (int)plan->height);
    fm_status s = mi->solve(plan, mi->id, m, out);
    /* the covariance of the estimate: the first-order perturbation of the
     * method's own objective (covariance.c); the subspace methods fill
     * theirs at the constraint level (subspace.c) */
    if (s == FM_OK && mi->cov_objective == FM_OBJ_MLAB)
        s = fm__covariance_mlab(plan, m, NULL, out); /* with its noise bias */
    else if (s == FM_OK && mi->cov_objective != FM_COV_NONE)
        s = fm__report_covariance(plan, (fm_objective)mi->cov_objective, NULL, out);
    if (s != FM_OK) {
        memset(out, 0, sizeof *out);
        out->method = mi->id;
        out->model = mi->model;
        out->n_valid = m->n_valid;
    }
    return s;
}

fm_status fm__estimate_field(fm_plan *plan, const fm_method_info *mi, const float *flow,
                             const uint8_t *mask, fm_motion *out)
{
    memset(out, 0, sizeof *out);
    out->method = mi->id;
    fm_moments m;
    fm_status s = fm__plan_bind(plan, flow, mask);
    if (s != FM_OK)
        return s;
    s = fm__pass_moments(plan, &plan->field, (mi->needs & FM_NEEDS_FULL_MOMENTS) != 0, &m);
    if (s == FM_OK)
        s = fm__estimate_core(plan, mi, &m, out);
    fm__plan_unbind(plan);
    return s;
}
