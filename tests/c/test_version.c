/* test_version.c - the version is written once (FM_VERSION_* in flowmotion.h):
 * fm_version() returns it, and CMake's project(VERSION), read from the same
 * header, agrees (FM_TEST_PROJECT_VERSION is CMake's PROJECT_VERSION). */
#include "test_util.h"

int main(void)
{
    const char *v = fm_version();
    CHECK(v != NULL);
    char expected[64];
    snprintf(expected, sizeof expected, "%d.%d.%d", FM_VERSION_MAJOR, FM_VERSION_MINOR,
             FM_VERSION_PATCH);
    CHECK(strcmp(v, expected) == 0);
    CHECK(strcmp(v, FM_TEST_PROJECT_VERSION) == 0);
    CHECK(strcmp(v, "0.2.0") == 0); /* issue 13: this release */
    CHECK(fm_version() == v);       /* a static string */
    printf("fm_version() = %s\n", v);
    return 0;
}
