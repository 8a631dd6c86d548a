/* Compiled into every morphsim FMU binary (build_fmus.py links it with fmi2_python.c).
 *
 * The binary embeds CPython and links libpython, but a native host dlopens it with RTLD_LOCAL,
 * so libpython lands in a local scope: Python's own extension modules (math, _ctypes, numpy),
 * which are not linked against libpython, then fail with "undefined symbol: PyFloat_Type".
 * This constructor runs when the binary is loaded, before any fmi2 call starts the
 * interpreter, and promotes libpython to the global scope (dlopen with RTLD_GLOBAL of an
 * already loaded library, RTLD_NOLOAD).
 */
#include <dlfcn.h>
#include <stdio.h>

#ifndef MORPHSIM_LIBPYTHON
#error "define MORPHSIM_LIBPYTHON as the soname of libpython, e.g. libpython3.11.so.1.0"
#endif

__attribute__((constructor)) static void morphsim_promote_libpython(void) {
    if (!dlopen(MORPHSIM_LIBPYTHON, RTLD_NOW | RTLD_GLOBAL | RTLD_NOLOAD)) {
        fprintf(stderr, "morphsim FMU: cannot promote %s to global scope: %s\n",
                MORPHSIM_LIBPYTHON, dlerror());
    }
}
