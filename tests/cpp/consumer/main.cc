// Loads a map and runs one controller step: proves the installed package links.
#include <cstdio>

#include "modemap/controller.hpp"

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: consumer MAP\n");
    return 2;
  }
  auto map = std::make_shared<const modemap::ModeSequenceMap>(modemap::LoadMap(argv[1]));
  modemap::Controller controller(map);
  const modemap::StepResult& r =
      controller.Step(map->sequences.at(0).vertices.colwise().mean().transpose());
  std::printf("u0 %.6f fallback %s\n", r.u[0], modemap::FallbackName(r.fallback));
  return r.fallback == modemap::Fallback::kNone ? 0 : 1;
}
