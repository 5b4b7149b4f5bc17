/* Compiled into the wheel's portable batch library (setup.py), never into a build's
 * C: whether this CPU and its OS run AVX2 and FMA code, so that spatialgen.cbatch can
 * load the library compiled for them (spatialkernels/_cbatch_avx2) where it can run.
 * GCC and Clang check the OS's support (XSAVE) too; elsewhere the answer is 0. */
int spatialkernels_cpu_avx2_fma(void);

int spatialkernels_cpu_avx2_fma(void) {
#if (defined(__x86_64__) || defined(__i386__)) && (defined(__GNUC__) || defined(__clang__))
    __builtin_cpu_init();
    return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
#else
    return 0;
#endif
}
