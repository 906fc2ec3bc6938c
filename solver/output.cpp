#include "solver/output.hpp"

#include <cstdio>
#include <filesystem>
#include <sstream>
#include <stdexcept>

namespace conedem {

namespace {

void data_array_vec3(std::ostream& o, const char* name, const std::vector<Vec3>& v) {
  o << "        <DataArray type=\"Float64\" Name=\"" << name << "\" NumberOfComponents=\"3\" format=\"ascii\">\n";
  char buf[96];
  for (const auto& x : v) {
    std::snprintf(buf, sizeof buf, "%.9g %.9g %.9g\n", x.x(), x.y(), x.z());
    o << buf;
  }
  o << "        </DataArray>\n";
}

void data_array_scalar(std::ostream& o, const std::string& name, const std::vector<double>& v) {
  o << "        <DataArray type=\"Float64\" Name=\"" << name << "\" format=\"ascii\">\n";
  char buf[40];
  for (double x : v) {
    std::snprintf(buf, sizeof buf, "%.9g\n", x);
    o << buf;
  }
  o << "        </DataArray>\n";
}

}  // namespace

void ensure_directory(const std::string& path) {
  std::error_code ec;
  std::filesystem::create_directories(path, ec);
  if (ec) throw std::runtime_error("cannot create directory " + path + ": " + ec.message());
}

void VtuSeries::write_frame(const World& w, const std::vector<ScalarField>& extra) {
  if (!enabled()) return;
  ensure_directory(dir_);
  char name[64];
  std::snprintf(name, sizeof name, "%s_%05zu.vtu", prefix_.c_str(), files_.size());
  const std::string path = dir_ + "/" + name;
  std::ofstream o(path);
  if (!o) throw std::runtime_error("cannot write " + path);
  const size_t n = w.p.size();
  o << "<?xml version=\"1.0\"?>\n<VTKFile type=\"UnstructuredGrid\" version=\"0.1\" byte_order=\"LittleEndian\">\n"
    << "  <UnstructuredGrid>\n    <Piece NumberOfPoints=\"" << n << "\" NumberOfCells=\"" << n << "\">\n"
    << "      <Points>\n";
  data_array_vec3(o, "position_m", w.p.pos);
  o << "      </Points>\n      <Cells>\n"
    << "        <DataArray type=\"Int64\" Name=\"connectivity\" format=\"ascii\">\n";
  for (size_t i = 0; i < n; ++i) o << i << '\n';
  o << "        </DataArray>\n        <DataArray type=\"Int64\" Name=\"offsets\" format=\"ascii\">\n";
  for (size_t i = 0; i < n; ++i) o << i + 1 << '\n';
  o << "        </DataArray>\n        <DataArray type=\"UInt8\" Name=\"types\" format=\"ascii\">\n";
  for (size_t i = 0; i < n; ++i) o << "1\n";  // VTK_VERTEX
  o << "        </DataArray>\n      </Cells>\n      <PointData Scalars=\"radius_m\" Vectors=\"velocity_m_s\">\n";
  std::vector<double> ids(n), radius(w.p.radius);
  for (size_t i = 0; i < n; ++i) ids[i] = static_cast<double>(w.p.id[i]);
  data_array_scalar(o, "id", ids);
  data_array_scalar(o, "radius_m", radius);
  data_array_vec3(o, "velocity_m_s", w.p.vel);
  std::vector<Vec3> disp(n);
  for (size_t i = 0; i < n; ++i) disp[i] = w.p.pos[i] - w.p.pos0[i];
  data_array_vec3(o, "displacement_m", disp);
  for (const auto& f : extra) data_array_scalar(o, f.name, f.values);
  o << "      </PointData>\n    </Piece>\n  </UnstructuredGrid>\n</VTKFile>\n";
  if (!o) throw std::runtime_error("write failed: " + path);
  files_.push_back(name);
  index_.add(name, w.time_s);
}

void write_segments_vtu(const std::string& path, const std::vector<Vec3>& a, const std::vector<Vec3>& b,
                        const std::vector<ScalarField>& cell_fields) {
  std::ofstream o(path);
  if (!o) throw std::runtime_error("cannot write " + path);
  const size_t n = a.size();
  std::vector<Vec3> pts;
  pts.reserve(2 * n);
  for (size_t k = 0; k < n; ++k) {
    pts.push_back(a[k]);
    pts.push_back(b[k]);
  }
  o << "<?xml version=\"1.0\"?>\n<VTKFile type=\"UnstructuredGrid\" version=\"0.1\" byte_order=\"LittleEndian\">\n"
    << "  <UnstructuredGrid>\n    <Piece NumberOfPoints=\"" << 2 * n << "\" NumberOfCells=\"" << n << "\">\n"
    << "      <Points>\n";
  data_array_vec3(o, "position_m", pts);
  o << "      </Points>\n      <Cells>\n        <DataArray type=\"Int64\" Name=\"connectivity\" format=\"ascii\">\n";
  for (size_t k = 0; k < n; ++k) o << 2 * k << ' ' << 2 * k + 1 << '\n';
  o << "        </DataArray>\n        <DataArray type=\"Int64\" Name=\"offsets\" format=\"ascii\">\n";
  for (size_t k = 0; k < n; ++k) o << 2 * (k + 1) << '\n';
  o << "        </DataArray>\n        <DataArray type=\"UInt8\" Name=\"types\" format=\"ascii\">\n";
  for (size_t k = 0; k < n; ++k) o << "3\n";  // VTK_LINE
  o << "        </DataArray>\n      </Cells>\n      <CellData>\n";
  for (const auto& f : cell_fields) data_array_scalar(o, f.name, f.values);
  o << "      </CellData>\n    </Piece>\n  </UnstructuredGrid>\n</VTKFile>\n";
}

void PvdIndex::add(const std::string& file, double time_s) {
  entries_.emplace_back(file, time_s);
  std::ofstream o(path_);
  o << "<?xml version=\"1.0\"?>\n<VTKFile type=\"Collection\" version=\"0.1\">\n  <Collection>\n";
  for (const auto& [f, t] : entries_) {
    char buf[512];
    std::snprintf(buf, sizeof buf, "    <DataSet timestep=\"%.9g\" part=\"0\" file=\"%s\"/>\n", t, f.c_str());
    o << buf;
  }
  o << "  </Collection>\n</VTKFile>\n";
}

std::vector<ScalarField> bond_fields(const World& w) {
  ScalarField intact{"bonds_intact", std::vector<double>(w.p.size(), 0.0)};
  ScalarField broken{"bonds_broken", std::vector<double>(w.p.size(), 0.0)};
  for (size_t k = 0; k < w.bonds.size(); ++k) {
    auto& f = w.bonds.state[k] == kBondIntact ? intact : broken;
    f.values[w.bonds.i[k]] += 1;
    f.values[w.bonds.j[k]] += 1;
  }
  ScalarField layer{"layer", std::vector<double>(w.p.size(), 0.0)};
  for (size_t i = 0; i < w.p.size(); ++i) layer.values[i] = w.p.layer[i];
  return {intact, broken, layer};
}

void write_bonds_vtu(const std::string& path, const World& w) {
  std::vector<Vec3> a, b;
  ScalarField state{"bond_state", {}};
  for (size_t k = 0; k < w.bonds.size(); ++k) {
    a.push_back(w.p.pos[w.bonds.i[k]]);
    b.push_back(w.p.pos[w.bonds.j[k]]);
    state.values.push_back(w.bonds.state[k]);
  }
  write_segments_vtu(path, a, b, {state});
}

void write_contact_network_vtu(const std::string& path, const World& w) {
  std::vector<Vec3> a, b;
  ScalarField force{"force_n", {}};
  for (size_t k = 0; k < w.contacts.size(); ++k) {
    const int32_t i = w.contacts.i[k], j = w.contacts.j[k];
    const double overlap = w.p.radius[i] + w.p.radius[j] - (w.p.pos[j] - w.p.pos[i]).norm();
    if (overlap <= 0.0) continue;
    const double fn = w.props(w.p.material[i], w.p.material[j]).kn * overlap;
    a.push_back(w.p.pos[i]);
    b.push_back(w.p.pos[j]);
    force.values.push_back(std::hypot(fn, w.contacts.shear[k].norm()));
  }
  write_segments_vtu(path, a, b, {force});
}

void write_revolution_vtu(const std::string& path, const Vec3& axis, const std::vector<std::pair<double, double>>& profile,
                          int segments) {
  std::ofstream o(path);
  if (!o) throw std::runtime_error("cannot write " + path);
  std::vector<Vec3> pts;
  for (const auto& [rho, z] : profile)
    for (int s = 0; s < segments; ++s) {
      const double a = 2.0 * M_PI * s / segments;
      pts.push_back(axis + Vec3(rho * std::cos(a), rho * std::sin(a), z));
    }
  const size_t rings = profile.size();
  const size_t n_cells = (rings - 1) * segments;
  o << "<?xml version=\"1.0\"?>\n<VTKFile type=\"UnstructuredGrid\" version=\"0.1\" byte_order=\"LittleEndian\">\n"
    << "  <UnstructuredGrid>\n    <Piece NumberOfPoints=\"" << pts.size() << "\" NumberOfCells=\"" << n_cells << "\">\n"
    << "      <Points>\n";
  data_array_vec3(o, "position_m", pts);
  o << "      </Points>\n      <Cells>\n        <DataArray type=\"Int64\" Name=\"connectivity\" format=\"ascii\">\n";
  for (size_t r = 0; r + 1 < rings; ++r)
    for (int s = 0; s < segments; ++s) {
      const size_t a = r * segments + s, b = r * segments + (s + 1) % segments;
      o << a << ' ' << b << ' ' << b + segments << ' ' << a + segments << '\n';
    }
  o << "        </DataArray>\n        <DataArray type=\"Int64\" Name=\"offsets\" format=\"ascii\">\n";
  for (size_t c = 0; c < n_cells; ++c) o << 4 * (c + 1) << '\n';
  o << "        </DataArray>\n        <DataArray type=\"UInt8\" Name=\"types\" format=\"ascii\">\n";
  for (size_t c = 0; c < n_cells; ++c) o << "9\n";  // VTK_QUAD
  o << "        </DataArray>\n      </Cells>\n    </Piece>\n  </UnstructuredGrid>\n</VTKFile>\n";
}

CsvWriter::CsvWriter(const std::string& path, const std::vector<std::string>& columns)
    : out_(path), n_columns_(columns.size()) {
  if (!out_) throw std::runtime_error("cannot write " + path);
  for (size_t k = 0; k < columns.size(); ++k) out_ << (k ? "," : "") << columns[k];
  out_ << '\n';
}

void CsvWriter::row(const std::vector<double>& values) {
  char buf[40];
  for (size_t k = 0; k < values.size(); ++k) {
    std::snprintf(buf, sizeof buf, "%.10g", values[k]);
    out_ << (k ? "," : "") << buf;
  }
  out_ << '\n';
}

std::string read_text_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error("cannot read " + path);
  std::ostringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

void write_text_file(const std::string& path, const std::string& text) {
  std::ofstream out(path, std::ios::binary);
  if (!out) throw std::runtime_error("cannot write " + path);
  out << text;
  if (!out) throw std::runtime_error("write failed: " + path);
}

}  // namespace conedem
