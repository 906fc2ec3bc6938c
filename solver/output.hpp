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

// A .pvd collection written after every added file, so a partial run stays readable.
class PvdIndex {
 public:
  PvdIndex() = default;
  explicit PvdIndex(std::string path) : path_(std::move(path)) {}
  void add(const std::string& file, double time_s);
  // The files listed so far (file name, time), and the same list taken over by a resumed run.
  const std::vector<std::pair<std::string, double>>& entries() const { return entries_; }
  void restore(std::vector<std::pair<std::string, double>> entries) { entries_ = std::move(entries); }

 private:
  std::string path_;
  std::vector<std::pair<std::string, double>> entries_;
};

// A VTU series: frame_<k>.vtu files and one series.pvd that lists them with their times.
class VtuSeries {
 public:
  VtuSeries() = default;
  VtuSeries(std::string dir, std::string prefix)
      : dir_(std::move(dir)), prefix_(std::move(prefix)), index_(dir_ + "/" + prefix_ + ".pvd") {}
  bool enabled() const { return !dir_.empty(); }
  // Writes particles (id, radius, velocity, displacement, and any extra fields) and updates
  // the .pvd index so a partial run is still readable.
  void write_frame(const World& w, const std::vector<ScalarField>& extra = {});
  const std::vector<std::string>& files() const { return files_; }
  std::string pvd_path() const { return dir_ + "/" + prefix_ + ".pvd"; }
  const PvdIndex& index() const { return index_; }
  // A resumed run continues the numbering and the index of the frames already written.
  void restore(std::vector<std::pair<std::string, double>> entries) {
    files_.clear();
    for (const auto& e : entries) files_.push_back(e.first);
    index_.restore(std::move(entries));
  }

 private:
  std::string dir_, prefix_;
  PvdIndex index_;
  std::vector<std::string> files_;
};

// Per-particle counts of intact and broken bonds (VTU point fields for ParaView).
std::vector<ScalarField> bond_fields(const World& w);
// Every bond as a line with its state (0 intact, 1 broken in tension, 2 broken in shear).
void write_bonds_vtu(const std::string& path, const World& w);
// Contact-force network: a line between the centres of each touching pair, with |F| (N).
void write_contact_network_vtu(const std::string& path, const World& w);
// Triangulated surface of revolution of a (rho, z) profile about the vertical axis at `axis`.
void write_revolution_vtu(const std::string& path, const Vec3& axis, const std::vector<std::pair<double, double>>& profile,
                          int segments = 32);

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
