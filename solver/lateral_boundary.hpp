#pragma once
// The lateral_boundary effect (solver/effects.hpp, docs/diagnosis.md): during the push the
// container's side walls hold a lateral confining stress instead of staying rigid. A servo
// (PFC-style) sets each side wall's normal velocity after every step from its measured stress:
//
//   sigma = F_n / A,   v_out = G (sigma - sigma_target),   G = alpha A / (k_n N_c dt),
//
// F_n the sum of the normal parts of the wall's contact forces, A its area in contact with the
// sample (box wall: the distance between the two walls across it times the sample height;
// cylinder: 2 pi R times the height), k_n the soil-wall contact stiffness, N_c the wall's
// contact count, alpha = 0.5: a step corrects at most half the force error the wall's contacts
// alone would carry, so the wall moves by less than the contacts' overlap change per step.
// |v_out| is capped (at the push velocity: the cone drives the lateral deformation, and a wall
// never outruns the soil that follows it); a wall with no contact moves in at the cap. Box
// walls are moved through their velocity (World moves them and sees the motion), the cylinder
// through its radius rate. The floor stays rigid.
#include <vector>

#include "solver/world.hpp"

namespace conedem {

struct LateralServo {
  std::vector<int> walls;          // side walls under control (four box planes or the cylinder)
  double target_pa = 0.0;          // sigma_target on every side wall
  double height_m = 0.0;           // sample height the contact areas are taken over
  double max_velocity_m_s = 0.0;   // cap on a wall's normal velocity
  double gain_fraction = 0.5;      // alpha
  uint16_t soil_material = 0;      // the particles' material (for the contact stiffness)
};

// The side walls of a container made by make_world (named wall_x-, wall_x+, wall_y-, wall_y+ or
// wall_cylinder); throws std::invalid_argument when there are none.
std::vector<int> container_side_walls(const World& w);

// The servo over the container's side walls.
LateralServo make_lateral_servo(const World& w, double target_pa, double height_m, double max_velocity_m_s,
                                uint16_t soil_material = 0);

// Area of side wall `wall` in contact with the sample, and its normal stress (Pa, compressive > 0).
double side_wall_area(const World& w, const LateralServo& s, int wall);
double side_wall_stress(const World& w, const LateralServo& s, int wall);

// Sets the side walls' normal velocities (planes) or radius rates (cylinder) from the stresses
// of the last step; call after every World::step.
void update_lateral_servo(World& w, const LateralServo& s);
// Stops the side walls where they are.
void stop_lateral_servo(World& w, const LateralServo& s);

}  // namespace conedem
