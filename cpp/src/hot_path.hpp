// MODEMAP_HOT marks the functions of a controller step (private to cpp/src). GCC and Clang put
// them in .text.hot, which the linker groups: the step's code then spans a few pages whatever
// unit it lives in, as it did when all of it was one translation unit. A step that starts with a
// cold cache (the caller ran other code since the last step: Python, LCM) measured about 1 us
// slower without it on the humanoid map (docs/cpp-core.md, "Layout of the core").
#pragma once

#if defined(__GNUC__) || defined(__clang__)
#define MODEMAP_HOT __attribute__((hot))
#else
#define MODEMAP_HOT
#endif
