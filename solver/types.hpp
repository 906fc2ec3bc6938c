#pragma once
// Small shared types of the DEM engine.
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstdint>
#include <functional>
#include <stdexcept>
#include <string>

namespace conedem {

using Vec3 = Eigen::Vector3d;

// A bad scenario value. `field` is the dotted JSON path of the offending key so that the CLI and
// the REST API can point at it.
class ConfigError : public std::runtime_error {
 public:
  ConfigError(std::string field, const std::string& message)
      : std::runtime_error(field + ": " + message), field_(std::move(field)), message_(message) {}
  const std::string& field() const { return field_; }
  const std::string& detail() const { return message_; }

 private:
  std::string field_;
  std::string message_;
};

// Thrown from inside a run when its cancel flag was raised.
class Cancelled : public std::runtime_error {
 public:
  Cancelled() : std::runtime_error("cancelled") {}
};

// Progress of a long computation: fraction in [0, 1] and a short human message.
struct Progress {
  double fraction = 0.0;
  std::string stage;
  std::string message;
};
using ProgressFn = std::function<void(const Progress&)>;

// splitmix64-seeded xoshiro256** generator: tiny, fast, and its state is four words, so a
// checkpoint restores it exactly (std:: distributions are implementation-defined, this is not).
class Rng {
 public:
  explicit Rng(uint64_t seed = 1) { reseed(seed); }
  void reseed(uint64_t seed) {
    for (auto& s : state_) {
      seed += 0x9E3779B97F4A7C15ull;
      uint64_t z = seed;
      z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
      z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
      s = z ^ (z >> 31);
    }
  }
  uint64_t next() {
    const uint64_t result = rotl(state_[1] * 5, 7) * 9;
    const uint64_t t = state_[1] << 17;
    state_[2] ^= state_[0];
    state_[3] ^= state_[1];
    state_[1] ^= state_[2];
    state_[0] ^= state_[3];
    state_[2] ^= t;
    state_[3] = rotl(state_[3], 45);
    return result;
  }
  // Uniform in [0, 1) with 53 random bits.
  double uniform() { return static_cast<double>(next() >> 11) * 0x1.0p-53; }
  double uniform(double lo, double hi) { return lo + (hi - lo) * uniform(); }
  // Standard normal (Box-Muller; one value per call keeps the state simple to checkpoint).
  double normal();
  const uint64_t* raw_state() const { return state_; }
  void set_raw_state(const uint64_t s[4]) {
    for (int k = 0; k < 4; ++k) state_[k] = s[k];
  }

 private:
  static uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }
  uint64_t state_[4];
};

}  // namespace conedem
