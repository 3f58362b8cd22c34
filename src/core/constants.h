// Mathematical constants, spelled once.
#pragma once

namespace dnd {

constexpr double kPi = 3.14159265358979323846;
constexpr double kDegreesPerRadian = 180.0 / kPi;

}  // namespace dnd
