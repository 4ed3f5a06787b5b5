#include "modemap/pwa_model.hpp"

#include "test_util.h"

namespace modemap {
namespace {

TEST(PwaModelTest, StepsInTheActiveModeAndRefusesOutside) {
  MODEMAP_REQUIRE_MAP(path);
  auto map = std::make_shared<const ModeSequenceMap>(LoadMap(path));
  PwaModel model(map);
  Eigen::Vector2d x(0.05, 0.2);
  Eigen::VectorXd u = Eigen::VectorXd::Constant(1, 0.5);
  int mode = -1;
  Eigen::VectorXd xn = model.Step(x, u, &mode);
  EXPECT_EQ(mode, 0);
  EXPECT_LT((xn - (map->modes[0].A * x + map->modes[0].B * u + map->modes[0].c)).norm(), 1e-15);
  EXPECT_EQ(model.ActiveMode(Eigen::Vector2d(0.11, 0.0), u), 1);
  EXPECT_THROW(model.Step(Eigen::Vector2d(5.0, 0.0), u), std::domain_error);
  EXPECT_THROW(model.Step(Eigen::Vector3d(0, 0, 0), u), std::invalid_argument);
  EXPECT_THROW(model.StepMode(7, x, u), std::out_of_range);
  EXPECT_THROW(PwaModel(nullptr), std::invalid_argument);
}

}  // namespace
}  // namespace modemap
