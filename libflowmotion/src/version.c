/*
 * version.c - fm_version(): the version of the library that is linked.
 *
 * The version is written in one place, FM_VERSION_MAJOR / _MINOR / _PATCH in
 * flowmotion.h. CMakeLists.txt reads it from there for project(VERSION) (the
 * shared library's soname, the CMake package, flowmotion.pc), pyproject.toml
 * reads it through scikit-build-core's regex provider (the wheel's metadata),
 * and flowmotion.__version__ is this function's string.
 */
#include "flowmotion.h"

#define FM_STRINGIFY_(x) #x
#define FM_STRINGIFY(x) FM_STRINGIFY_(x)

const char *fm_version(void)
{
    return FM_STRINGIFY(FM_VERSION_MAJOR) "." FM_STRINGIFY(FM_VERSION_MINOR) "."
           FM_STRINGIFY(FM_VERSION_PATCH);
}
