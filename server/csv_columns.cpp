#include "server/csv_columns.hpp"

#include <cmath>
#include <fstream>
#include <sstream>
#include <stdexcept>
#include <vector>

namespace conedem {

using nlohmann::json;

json csv_columns(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error("cannot read " + path);
  std::string line;
  std::vector<std::string> names;
  std::vector<json> columns;
  auto split = [](const std::string& text) {
    std::vector<std::string> cells;
    std::stringstream ss(text);
    std::string cell;
    while (std::getline(ss, cell, ',')) cells.push_back(cell);
    return cells;
  };
  while (std::getline(in, line)) {
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (line.empty() || line[0] == '#') continue;
    const auto cells = split(line);
    if (names.empty()) {
      names = cells;
      columns.assign(names.size(), json::array());
      continue;
    }
    if (cells.size() != names.size()) continue;
    for (size_t k = 0; k < cells.size(); ++k) {
      char* end = nullptr;
      const double x = std::strtod(cells[k].c_str(), &end);
      columns[k].push_back(end != cells[k].c_str() && *end == '\0' && std::isfinite(x) ? json(x) : json());
    }
  }
  json out = json::object();
  for (size_t k = 0; k < names.size(); ++k) out[names[k]] = std::move(columns[k]);
  return out;
}

}  // namespace conedem
