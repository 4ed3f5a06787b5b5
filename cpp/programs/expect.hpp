// The check of the program tests (state_filter_test.cpp, decode_fuzz_test.cpp): EXPECT(cond)
// prints the failed condition with its place and counts it in `failures` (each test's main
// exits nonzero when any failed).
#pragma once

#include <cstdio>

namespace modemap_programs::test {
inline int failures = 0;
}  // namespace modemap_programs::test

#define EXPECT(cond)                                                           \
  do {                                                                         \
    if (!(cond)) {                                                             \
      std::fprintf(stderr, "%s:%d: expected %s\n", __FILE__, __LINE__, #cond); \
      ++::modemap_programs::test::failures;                                    \
    }                                                                          \
  } while (0)
