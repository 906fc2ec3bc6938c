#pragma once
// Files for users of DEM codes: VTU particle frames with a .pvd index for ParaView, and CSV
// time series with units in the column names.
#include <fstream>
#include <string>
#include <vector>

#include "solver/world.hpp"

namespace conedem {

// Extra per-particle scalar field for a VTU frame.
struct ScalarField {
  std::string name;
  std::vector<double> values;
};

// A VTU series: frame_<k>.vtu files and one series.pvd that lists them with their times.
class VtuSeries {
 public:
  VtuSeries() = default;
  VtuSeries(std::string dir, std::string prefix) : dir_(std::move(dir)), prefix_(std::move(prefix)) {}
  bool enabled() const { return !dir_.empty(); }
  // Writes particles (id, radius, velocity, displacement, and any extra fields) and updates
  // the .pvd index so a partial run is still readable.
  void write_frame(const World& w, const std::vector<ScalarField>& extra = {});
  const std::vector<std::string>& files() const { return files_; }
  std::string pvd_path() const { return dir_ + "/" + prefix_ + ".pvd"; }

 private:
  void write_pvd() const;
  std::string dir_, prefix_;
  std::vector<std::string> files_;
  std::vector<double> times_;
};

// Line segments with a scalar per segment (contact-force network, bonds) as a VTU file.
void write_segments_vtu(const std::string& path, const std::vector<Vec3>& a, const std::vector<Vec3>& b,
                        const std::vector<ScalarField>& cell_fields);

// Plain CSV writer: header once, then rows of numbers.
class CsvWriter {
 public:
  CsvWriter() = default;
  CsvWriter(const std::string& path, const std::vector<std::string>& columns);
  bool is_open() const { return out_.is_open(); }
  void row(const std::vector<double>& values);
  void flush() { out_.flush(); }

 private:
  std::ofstream out_;
  size_t n_columns_ = 0;
};

std::string read_text_file(const std::string& path);
void write_text_file(const std::string& path, const std::string& text);
void ensure_directory(const std::string& path);

}  // namespace conedem
