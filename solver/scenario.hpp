#pragma once
// The scenario: every input of a run, in SI units, with its defaults. `conedem defaults`
// prints it resolved; the CLI and the REST API take the same JSON with any key omitted.
#include <string>
#include <vector>

#include "solver/effects.hpp"
#include "solver/schema.hpp"

namespace conedem {

struct ContainerConfig {
  std::string shape = "box";  // "box" (square section) or "cylinder"
  double side_m = 0.12;       // box side; default: the paper's best rectangular model
  double diameter_m = 0.1354; // cylinder diameter (equal area to the 0.12 m box)
  double height_m = 0.20;     // model height after trimming

  double section_area_m2() const;
  // Half-widths of the bounding box of the section (x and y).
  double half_width_m() const { return shape == "box" ? 0.5 * side_m : 0.5 * diameter_m; }
};

struct ParticleConfig {
  double radius_min_m = 2.5e-3;
  double radius_max_m = 3.75e-3;
  std::string radius_distribution = "uniform";  // "uniform" in radius
  double density_kg_m3 = 2550.0;                // 1632 / (1 - 0.36): the paper's soil
  double kn_n_m = 2.0e6;                        // ball normal stiffness (series: contact = kn/2)
  double ks_n_m = 2.0e6;                        // ball shear stiffness (paper: ks = kn)
  double friction = 0.5;                        // ball friction coefficient
  long long count = 0;                          // 0: derived from the container volume
};

struct WallConfig {
  double kn_n_m = 2.0e6;  // container wall stiffness (in series with the ball's)
  double ks_n_m = 2.0e6;
  double friction = 0.3;  // soil-container friction
};

struct ContactConfig {
  // Viscous dashpots as fractions of critical damping (PFC dp_nratio / dp_sratio).
  double damping_normal_ratio = 0.0;
  double damping_shear_ratio = 0.0;
};

struct SolverConfig {
  double gravity_m_s2 = 9.81;
  double local_damping = 0.7;   // PFC local non-viscous damping alpha
  std::string dt_mode = "auto"; // "auto" or "fixed"
  double dt_s = 1e-6;           // used when dt_mode = "fixed"
  double dt_safety = 0.8;       // auto: safety x min sqrt(m/sum k), sqrt(I/sum k_rot)
  int dt_refresh_steps = 100;   // auto: re-estimate this often (and at every list rebuild)
  double skin_ratio = 0.1;      // Verlet skin / mean particle diameter
};

struct SettleConfig {
  double ratio_target = 2e-3;       // stop when the mean unbalanced-force ratio is below this
  long long max_steps = 2000000;
  int check_every_steps = 500;
  double deposit_friction = 0.1;    // ball friction while depositing (lower packs denser: see docs)
  double deposit_damping = 0.1;     // local damping while depositing (0.7 slows the fall to 0.3 g)
  double fill_factor = 1.12;        // particles generated / particles expected below the height
  double expected_porosity = 0.38;  // used only to estimate how many particles to generate
  double lattice_gap_ratio = 0.05;  // generation lattice spacing = 2 r_max (1 + gap)
};

// A depth interval of the sample with its own properties. Depths are measured down from the
// sample surface; a layer spans from the previous layer's bottom (or the surface) to its own.
struct LayerConfig {
  double bottom_depth_m = 10.0;
  double bond_kn_pa_m = 4e10;           // bond normal stiffness per unit area
  double bond_ks_pa_m = 4e10;           // bond shear stiffness per unit area
  double bond_tensile_strength_pa = 6.4e5;
  double bond_shear_strength_pa = 6.4e5;  // cohesion when bonds.strength_model = "mohr_coulomb"
  double bond_friction_angle_deg = 0.0;   // used by "mohr_coulomb"
};

struct BondConfig {
  bool enabled = true;
  double radius_multiplier = 1.0;   // lambda: Rb = lambda min(R1, R2)
  double moment_factor = 1.0;       // beta in the peripheral stresses
  double install_gap_ratio = 0.05;  // bond pairs whose gap < ratio x mean radius
  std::string strength_model = "constant";  // "constant" or "mohr_coulomb"
};

inline std::vector<LayerConfig> paper_layers() {
  LayerConfig top;
  top.bottom_depth_m = 0.08;
  top.bond_tensile_strength_pa = top.bond_shear_strength_pa = 4.27e5;
  LayerConfig bottom;
  bottom.bottom_depth_m = 10.0;
  bottom.bond_tensile_strength_pa = bottom.bond_shear_strength_pa = 6.4e5;
  return {top, bottom};
}

// The virtual direct shear test (the paper's box and loads).
struct ShearConfig {
  double box_side_m = 0.06;
  double box_height_m = 0.0508;           // split at mid-height
  std::vector<double> normal_loads_n = {480.0, 615.0, 750.0, 885.0};
  int layer = 0;                           // whose bond properties the specimen gets
  double shear_velocity_m_s = 0.02;        // upper half, horizontal
  double shear_distance_m = 0.006;         // 10 % of the box side
  double servo_gain = 0.5;                 // fraction of the stiffness-limited gain
  double servo_max_velocity_m_s = 0.05;
  double consolidation_tolerance = 0.01;   // normal force within 1 % before shearing
  long long max_consolidation_steps = 400000;
  int record_every_steps = 100;
  double peak_window_m = 0.25e-3;          // peak = mean within +-0.25 mm of the maximum
  int parallel = 0;                        // loads run at once (0: one per core)
};

// The cone penetration test (the paper's Eijkelkamp cone by default).
struct PenetrationConfig {
  double apex_angle_deg = 60.0;
  double projected_area_m2 = 2e-4;  // base diameter 15.96 mm
  double shaft_diameter_m = 0.010;  // probing rod (assumed 10 mm; see docs/penetration.md)
  // The paper's rate. bench/rate_study.sh (docs/penetration.md) found no faster rate within the
  // seed-to-seed spread: 0.03 m/s (--fast) reads CI 20-29 % high, 0.1 m/s 65-90 % high.
  double velocity_m_s = 0.01;
  double depth_m = 0.15;
  double tool_kn_n_m = 2.0e6;       // soil-metal contact (in series with the ball's)
  double tool_ks_n_m = 2.0e6;
  double tool_friction = 0.3;       // soil-metal friction on cone and shaft
  int sample_every_steps = 1000;    // the paper samples every 1000 cycles
  double sample_every_m = 0.0;      // > 0: sample every this much depth instead
  double comparison_step_m = 0.01;  // binned profile every 0.01 m (the field depths)
  int trend_degree = 1;             // OLS trend polynomial degree
};

// The paper's geometry study: shapes x area ratios x heights.
struct SweepConfig {
  std::vector<std::string> shapes = {"box", "cylinder"};
  std::vector<double> area_ratios = {18, 32, 50, 72, 98};
  std::vector<double> heights_m = {0.20, 0.25, 0.30, 0.35};
  int parallel = 0;  // models at once (0: one per core)
};

struct OutputConfig {
  bool vtu = true;        // write a VTU series with a .pvd index
  int vtu_frames = 10;    // frames per run phase
  int csv_every_steps = 1000;
};

struct Scenario {
  long long seed = 1;
  int threads = 1;
  ContainerConfig container;
  ParticleConfig particles;
  WallConfig walls;
  ContactConfig contact;
  SolverConfig solver;
  SettleConfig settle;
  OutputConfig output;
  BondConfig bonds;
  std::vector<LayerConfig> layers = paper_layers();
  ShearConfig shear;
  PenetrationConfig penetration;
  SweepConfig sweep;
  EffectsConfig effects;  // candidate extensions, all off by default (solver/effects.hpp)
  json extra = json::object();  // sections owned by later modules, passed through verbatim

  double mean_radius_m() const { return 0.5 * (particles.radius_min_m + particles.radius_max_m); }
  // Mean particle volume for the radius distribution (uniform in r: E[r^3]).
  double mean_particle_volume_m3() const;
  // Particles expected below the model height at the expected porosity.
  double expected_particle_count() const;
};

template <class V>
void describe(V& v, Scenario& s) {
  v.field("seed", s.seed, in_range(0, 9.0e15));
  v.field("threads", s.threads, in_range(1, 256));
  v.section("container", [&](auto& c) {
    c.field("shape", s.container.shape, one_of({"box", "cylinder"}));
    c.field("side_m", s.container.side_m, positive());
    c.field("diameter_m", s.container.diameter_m, positive());
    c.field("height_m", s.container.height_m, positive());
  });
  v.section("particles", [&](auto& p) {
    p.field("radius_min_m", s.particles.radius_min_m, positive());
    p.field("radius_max_m", s.particles.radius_max_m, positive());
    p.field("radius_distribution", s.particles.radius_distribution, one_of({"uniform"}));
    p.field("density_kg_m3", s.particles.density_kg_m3, positive());
    p.field("kn_n_m", s.particles.kn_n_m, positive());
    p.field("ks_n_m", s.particles.ks_n_m, non_negative());
    p.field("friction", s.particles.friction, non_negative());
    p.field("count", s.particles.count, in_range(0, 5e7));
    p.require(s.particles.radius_max_m >= s.particles.radius_min_m, "radius_max_m",
              "must be >= particles.radius_min_m");
  });
  v.section("walls", [&](auto& w) {
    w.field("kn_n_m", s.walls.kn_n_m, positive());
    w.field("ks_n_m", s.walls.ks_n_m, non_negative());
    w.field("friction", s.walls.friction, non_negative());
  });
  v.section("contact", [&](auto& c) {
    c.field("damping_normal_ratio", s.contact.damping_normal_ratio, in_range(0, 1));
    c.field("damping_shear_ratio", s.contact.damping_shear_ratio, in_range(0, 1));
  });
  v.section("solver", [&](auto& c) {
    c.field("gravity_m_s2", s.solver.gravity_m_s2, any_value());
    c.field("local_damping", s.solver.local_damping, Bounds{0.0, 1.0, false, true, {}});
    c.field("dt_mode", s.solver.dt_mode, one_of({"auto", "fixed"}));
    c.field("dt_s", s.solver.dt_s, positive());
    c.field("dt_safety", s.solver.dt_safety, Bounds{0.0, 1.0, true, false, {}});
    c.field("dt_refresh_steps", s.solver.dt_refresh_steps, in_range(1, 1e9));
    c.field("skin_ratio", s.solver.skin_ratio, Bounds{0.0, 2.0, true, false, {}});
  });
  v.section("settle", [&](auto& c) {
    c.field("ratio_target", s.settle.ratio_target, open_range(0, 1));
    c.field("max_steps", s.settle.max_steps, in_range(1, 1e12));
    c.field("check_every_steps", s.settle.check_every_steps, in_range(1, 1e9));
    c.field("deposit_friction", s.settle.deposit_friction, non_negative());
    c.field("deposit_damping", s.settle.deposit_damping, Bounds{0.0, 1.0, false, true, {}});
    c.field("fill_factor", s.settle.fill_factor, in_range(1.0, 3.0));
    c.field("expected_porosity", s.settle.expected_porosity, open_range(0.2, 0.8));
    c.field("lattice_gap_ratio", s.settle.lattice_gap_ratio, in_range(0.0, 1.0));
  });
  v.section("bonds", [&](auto& c) {
    c.field("enabled", s.bonds.enabled);
    c.field("radius_multiplier", s.bonds.radius_multiplier, Bounds{0.0, 2.0, true, false, {}});
    c.field("moment_factor", s.bonds.moment_factor, in_range(0.0, 1.0));
    c.field("install_gap_ratio", s.bonds.install_gap_ratio, in_range(0.0, 1.0));
    c.field("strength_model", s.bonds.strength_model, one_of({"constant", "mohr_coulomb"}));
  });
  v.list("layers", s.layers, [](auto& c, LayerConfig& l) {
    c.field("bottom_depth_m", l.bottom_depth_m, positive());
    c.field("bond_kn_pa_m", l.bond_kn_pa_m, positive());
    c.field("bond_ks_pa_m", l.bond_ks_pa_m, positive());
    c.field("bond_tensile_strength_pa", l.bond_tensile_strength_pa, positive());
    c.field("bond_shear_strength_pa", l.bond_shear_strength_pa, positive());
    c.field("bond_friction_angle_deg", l.bond_friction_angle_deg, Bounds{0.0, 90.0, false, true, {}});
  });
  v.section("shear", [&](auto& c) {
    c.field("box_side_m", s.shear.box_side_m, positive());
    c.field("box_height_m", s.shear.box_height_m, positive());
    c.field("normal_loads_n", s.shear.normal_loads_n, positive());
    c.field("layer", s.shear.layer, in_range(0, 199));
    c.field("shear_velocity_m_s", s.shear.shear_velocity_m_s, positive());
    c.field("shear_distance_m", s.shear.shear_distance_m, positive());
    c.field("servo_gain", s.shear.servo_gain, Bounds{0.0, 1.0, true, false, {}});
    c.field("servo_max_velocity_m_s", s.shear.servo_max_velocity_m_s, positive());
    c.field("consolidation_tolerance", s.shear.consolidation_tolerance, open_range(0.0, 0.5));
    c.field("max_consolidation_steps", s.shear.max_consolidation_steps, in_range(1, 1e12));
    c.field("record_every_steps", s.shear.record_every_steps, in_range(1, 1e9));
    c.field("peak_window_m", s.shear.peak_window_m, non_negative());
    c.field("parallel", s.shear.parallel, in_range(0, 256));
  });
  v.section("penetration", [&](auto& c) {
    c.field("apex_angle_deg", s.penetration.apex_angle_deg, open_range(0.0, 180.0));
    c.field("projected_area_m2", s.penetration.projected_area_m2, positive());
    c.field("shaft_diameter_m", s.penetration.shaft_diameter_m, positive());
    c.field("velocity_m_s", s.penetration.velocity_m_s, positive());
    c.field("depth_m", s.penetration.depth_m, positive());
    c.field("tool_kn_n_m", s.penetration.tool_kn_n_m, positive());
    c.field("tool_ks_n_m", s.penetration.tool_ks_n_m, non_negative());
    c.field("tool_friction", s.penetration.tool_friction, non_negative());
    c.field("sample_every_steps", s.penetration.sample_every_steps, in_range(1, 1e9));
    c.field("sample_every_m", s.penetration.sample_every_m, non_negative());
    c.field("comparison_step_m", s.penetration.comparison_step_m, positive());
    c.field("trend_degree", s.penetration.trend_degree, in_range(0, 5));
  });
  v.section("sweep", [&](auto& c) {
    c.raw_strings("shapes", s.sweep.shapes, {"box", "cylinder"});
    c.field("area_ratios", s.sweep.area_ratios, positive());
    c.field("heights_m", s.sweep.heights_m, positive());
    c.field("parallel", s.sweep.parallel, in_range(0, 256));
  });
  v.section("effects", [&](auto& e) {
    auto range = [](const char* effect, const char* key) {
      const EffectParameter& p = effect_parameter(effect, key);
      return in_range(p.lower, p.upper);
    };
    EffectsConfig& x = s.effects;
    e.section("rolling_resistance", [&](auto& c) {
      c.field("enabled", x.rolling_resistance.enabled);
      c.field("coefficient", x.rolling_resistance.coefficient, range("rolling_resistance", "coefficient"));
    });
    e.section("compacted_layer", [&](auto& c) {
      c.field("enabled", x.compacted_layer.enabled);
      c.field("top_depth_m", x.compacted_layer.top_depth_m, range("compacted_layer", "top_depth_m"));
      c.field("thickness_m", x.compacted_layer.thickness_m, range("compacted_layer", "thickness_m"));
      c.field("factor", x.compacted_layer.factor, range("compacted_layer", "factor"));
      c.field("edge_m", x.compacted_layer.edge_m, range("compacted_layer", "edge_m"));
      c.require(x.compacted_layer.edge_m <= x.compacted_layer.thickness_m, "edge_m",
                "must not exceed effects.compacted_layer.thickness_m");
    });
    e.section("strength_gradient", [&](auto& c) {
      c.field("enabled", x.strength_gradient.enabled);
      c.field("per_m", x.strength_gradient.per_m, range("strength_gradient", "per_m"));
    });
    e.section("tool_interface", [&](auto& c) {
      c.field("enabled", x.tool_interface.enabled);
      c.field("friction", x.tool_interface.friction, range("tool_interface", "friction"));
      c.field("adhesion_kpa", x.tool_interface.adhesion_kpa, range("tool_interface", "adhesion_kpa"));
    });
    e.section("moisture_suction", [&](auto& c) {
      c.field("enabled", x.moisture_suction.enabled);
      c.field("suction_kpa", x.moisture_suction.suction_kpa, range("moisture_suction", "suction_kpa"));
    });
    e.section("lateral_boundary", [&](auto& c) {
      c.field("enabled", x.lateral_boundary.enabled);
      c.field("lateral_stress_kpa", x.lateral_boundary.lateral_stress_kpa, range("lateral_boundary", "lateral_stress_kpa"));
    });
  });
  v.section("output", [&](auto& c) {
    c.field("vtu", s.output.vtu);
    c.field("vtu_frames", s.output.vtu_frames, in_range(1, 100000));
    c.field("csv_every_steps", s.output.csv_every_steps, in_range(1, 1e9));
  });
}

// Parse and validate (throws ConfigError naming the key). Sections named in `extra_sections`
// are kept verbatim in Scenario::extra for the modules that own them.
Scenario scenario_from_json(const json& j, const std::vector<std::string>& extra_sections = {});
json scenario_to_json(const Scenario& s);
// Index of the layer holding a depth below the surface (the deepest layer continues down).
size_t layer_index(const std::vector<LayerConfig>& layers, double depth_m);
// Checks that need several fields (container versus particle size, ...).
void validate_scenario(const Scenario& s);

}  // namespace conedem
