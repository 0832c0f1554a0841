/* test_api.c - the API contract: status strings, method names, NULL-safe
 * destroy, device selection, options. */
#include "test_util.h"

int main(void)
{
    /* every status has a distinct, non-empty description */
    for (int s = 0; s <= FM_ERR_FORKED; ++s) {
        const char *a = fm_status_string((fm_status)s);
        CHECK(a && *a && strcmp(a, "unknown status code") != 0);
        for (int t = 0; t < s; ++t)
            CHECK(strcmp(a, fm_status_string((fm_status)t)) != 0);
    }
    CHECK(strcmp(fm_status_string((fm_status)999), "unknown status code") == 0);
    CHECK(strstr(fm_status_string(FM_ERR_NO_PLATFORM), "pocl-opencl-icd") != NULL);

    /* method names round-trip */
    const fm_method ms[] = {FM_METHOD_BH_TRANSLATION, FM_METHOD_BH_ROTATION, FM_METHOD_BH_LAGRANGE,
                            FM_METHOD_BH_GENERAL, FM_METHOD_BH_ML2, FM_METHOD_BH_TRANSLATION_WZ,
                            FM_METHOD_BH_TRANSLATION_UV, FM_METHOD_SUBSPACE_BIASED,
                            FM_METHOD_SUBSPACE_DITHERED, FM_METHOD_SUBSPACE_UNBIASED,
                            FM_METHOD_SUBSPACE_WHITENED, FM_METHOD_SUBSPACE_OPTIMIZED};
    for (size_t i = 0; i < sizeof ms / sizeof ms[0]; ++i) {
        fm_method back;
        CHECK_OK(fm_method_from_name(fm_method_name(ms[i]), &back));
        CHECK(back == ms[i]);
    }
    fm_method m;
    CHECK_STATUS(fm_method_from_name("bh-nonsense", &m), FM_ERR_UNKNOWN_METHOD);
    CHECK(strstr(fm_last_error(), "bh-translation") != NULL); /* lists the known names */
    CHECK(fm_method_name((fm_method)77) == NULL);

    /* destroy accepts NULL */
    fm_context_destroy(NULL);
    fm_plan_destroy(NULL);

    fm_options o;
    fm_options_init(&o);
    CHECK(o.struct_size == sizeof o);

    char list[4096];
    CHECK_OK(fm_list_devices(list, sizeof list));
    CHECK(strstr(list, "0: ") == list);

    fm_context *ctx = fm_test_context();
    CHECK(strlen(fm_context_device_name(ctx)) > 0);
    fm_context_destroy(ctx);

    /* explicit selection by index and by name substring, and failures */
    CHECK_OK(fm_context_create("0", &ctx));
    char name[64];
    snprintf(name, sizeof name, "%.5s", fm_context_device_name(ctx));
    fm_context_destroy(ctx);
    for (char *p = name; *p; ++p) /* the match ignores case */
        *p = (char)((*p >= 'a' && *p <= 'z') ? *p - 32 : *p);
    ctx = NULL;
    CHECK_OK(fm_context_create(name, &ctx));
    CHECK(ctx != NULL);
    fm_context_destroy(ctx);
    ctx = (fm_context *)1;
    CHECK_STATUS(fm_context_create("no-such-device-xyz", &ctx), FM_ERR_NO_DEVICE);
    CHECK(ctx == NULL);
    CHECK(strstr(fm_last_error(), "no-such-device-xyz") != NULL);
    CHECK_STATUS(fm_context_create("42", &ctx), FM_ERR_NO_DEVICE);

    /* FLOWMOTION_DEVICE is honoured when no name is given */
    setenv("FLOWMOTION_DEVICE", "no-such-device-xyz", 1);
    CHECK_STATUS(fm_context_create(NULL, &ctx), FM_ERR_NO_DEVICE);
    unsetenv("FLOWMOTION_DEVICE");

    /* a kernel build failure returns the compiler's log */
    setenv("FLOWMOTION_CL_OPTIONS", "-DFM_BLOCK=not_a_number", 1);
    CHECK_STATUS(fm_context_create(NULL, &ctx), FM_ERR_BUILD_FAILED);
    CHECK(strstr(fm_last_error(), "build log") != NULL);
    CHECK(strstr(fm_last_error(), "moments.cl") != NULL);
    CHECK(fm_last_cl_error() == -11 /* CL_BUILD_PROGRAM_FAILURE */);
    unsetenv("FLOWMOTION_CL_OPTIONS");
    return fm_test_finish("test_api");
}
