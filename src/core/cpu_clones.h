// The instruction sets of the hand-vectorised CPU loops: each DND_CPU_CLONES function is compiled for AVX-512,
// AVX2 and the baseline and the best one is picked at load time (GCC's function multi-versioning). Those with
// clamps vectorise because their files are built with -fno-trapping-math (CMakeLists.txt), which lets the
// compiler turn the comparisons into selects.
#pragma once

#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__)
#define DND_CPU_CLONES __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
#else
#define DND_CPU_CLONES
#endif
