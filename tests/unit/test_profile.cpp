// Measured-profile parsers: the real Eijkelkamp export, CSV, JSON, and broken files.

#include <catch2/catch.hpp>

#include <cmath>
#include <fstream>
#include <limits>
#include <sstream>
#include <string>
#include <vector>

#include "optimizer/measured_profile.hpp"

using namespace conedem;
using Catch::Matchers::Contains;

namespace {

const std::string kExportPath = CONEDEM_REPO_DIR "/data/eijkelkamp/harper_adams_2026-01-22.txt";

std::string read_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  REQUIRE(in.good());
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

// The raw readings of the export, read here with plain string handling (not the parser
// under test): one vector per probe, one value per cm, -1 kept as is.
std::vector<std::vector<double>> raw_probe_rows(const std::string& text) {
  std::vector<std::vector<double>> rows;
  std::istringstream lines(text);
  std::string line;
  while (std::getline(lines, line)) {
    if (line.rfind("PLOT-", 0) != 0) continue;
    std::vector<double> values;
    std::istringstream fields(line);
    std::string field;
    int column = 0;
    while (std::getline(fields, field, '\t')) {
      if (column++ >= 2) values.push_back(std::stod(field));
    }
    rows.push_back(values);
  }
  return rows;
}

struct DepthStats {
  double mean = 0, sd = 0;
  int n = 0;
};

DepthStats stats_at_cm(const std::vector<std::vector<double>>& rows, std::size_t cm) {
  std::vector<double> v;
  for (const auto& row : rows) {
    if (row.at(cm) != -1.0) v.push_back(row.at(cm));
  }
  DepthStats s;
  s.n = static_cast<int>(v.size());
  for (double x : v) s.mean += x / static_cast<double>(v.size());
  double ss = 0;
  for (double x : v) ss += (x - s.mean) * (x - s.mean);
  s.sd = v.size() > 1 ? std::sqrt(ss / static_cast<double>(v.size() - 1)) : 0.0;
  return s;
}

std::size_t index_of_depth(const MeasuredProfile& p, double depth_m) {
  for (std::size_t i = 0; i < p.size(); ++i) {
    if (std::abs(p.depth_m[i] - depth_m) < 1e-9) return i;
  }
  FAIL("depth " << depth_m << " not in profile");
  return 0;
}

template <typename F>
ProfileError profile_error_of(F&& parse) {
  try {
    parse();
  } catch (const ProfileError& e) {
    return e;
  }
  FAIL("expected a ProfileError");
  throw std::logic_error("unreachable");
}

// A small export in the Penetro Viewer layout: 3 probes, 6 values (0..5 cm).
std::string small_export(const std::vector<std::string>& rows, const std::string& eol = "\r\n",
                         const std::string& done = "3") {
  std::string text = "Eijkelkamp Penetro Viewer Vs. 6.08" + eol + eol;
  text += "Serial number      :\t1" + eol;
  text += "Nr of pen done     :\t" + done + eol;
  text += "Cone type          :\t1.0cm2\t30deg" + eol;
  text += "Penetrationspeed   :\t5\tmm/s" + eol;
  text += "Depth meas unit    :    cm" + eol;
  text += "Pressure meas unit :    MPascal" + eol + eol;
  text += "PENETRATION DATA" + eol;
  for (const auto& r : rows) text += r + eol;
  return text;
}

}  // namespace

// ------------------------------------------------------------------------ Eijkelkamp

TEST_CASE("profile: the real Eijkelkamp export gives per-depth mean, sd and count", "[profile][eijkelkamp]") {
  const std::string text = read_file(kExportPath);
  const auto rows = raw_probe_rows(text);
  REQUIRE(rows.size() == 16);

  REQUIRE(detect_profile_format(text) == ProfileFormat::eijkelkamp);
  const MeasuredProfile p = load_profile_file(kExportPath);
  CHECK(p.format == "eijkelkamp");

  // Values per cm from 0 to 81 cm; every depth was reached by at least one probe.
  REQUIRE(p.size() == rows.front().size());
  // The probes' correlation along depth (0.8680 worked out from the file by a separate script:
  // deviations from each centimetre's mean over its sd, neighbour products over mean squares).
  CHECK(p.metadata["probe_lag1_correlation"].get<double>() == Approx(0.8680).margin(5e-4));
  CHECK(p.metadata["probe_lag_m"].get<double>() == 0.01);
  CHECK(p.depth_m.front() == 0.0);
  CHECK(p.depth_m.back() == Approx(0.81));

  for (const std::size_t cm : {5u, 10u, 15u, 30u, 70u, 75u, 81u}) {
    INFO("depth " << cm << " cm");
    const DepthStats expected = stats_at_cm(rows, cm);
    const std::size_t i = index_of_depth(p, static_cast<double>(cm) / 100.0);
    CHECK(p.n[i] == expected.n);
    CHECK(p.ci_mpa[i] == Approx(expected.mean).epsilon(1e-12));
    CHECK(p.sd_mpa[i] == Approx(expected.sd).epsilon(1e-12));
  }

  // The same figures worked out by hand from the file, as a check on the test's own
  // arithmetic: at 5 cm all 16 probes read, sum 3.4 MPa.
  const std::size_t at5 = index_of_depth(p, 0.05);
  CHECK(p.depth_m[at5] == 0.05);
  CHECK(p.n[at5] == 16);
  CHECK(p.ci_mpa[at5] == Approx(0.2125));
  CHECK(p.sd_mpa[at5] == Approx(0.182117178).epsilon(1e-8));
  // Probes stopped one after another near the bottom: 8 of 16 reached 81 cm.
  CHECK(p.n.back() == 8);
  CHECK(p.ci_mpa.back() == Approx(3.1875));
  // At the surface every probe reads 0: a real reading, kept, with no spread.
  CHECK(p.n.front() == 16);
  CHECK(p.ci_mpa.front() == 0.0);
  CHECK(p.sd_mpa.front() == 0.0);
}

TEST_CASE("profile: the real Eijkelkamp export keeps its header metadata", "[profile][eijkelkamp]") {
  const MeasuredProfile p = parse_eijkelkamp(read_file(kExportPath));
  const auto& m = p.metadata;
  CHECK(m.at("software") == "Eijkelkamp Penetro Viewer Vs. 6.08");
  CHECK(m.at("serial_number") == "42323710");
  CHECK(m.at("project") == "26012238");
  CHECK(m.at("username") == "ERP");
  CHECK(m.at("plot_date") == "22-01-26");
  CHECK(m.at("cone_type") == "2.0cm2 60deg");
  CHECK(m.at("cone_area_cm2").get<double>() == Approx(2.0));
  CHECK(m.at("cone_angle_deg").get<double>() == Approx(60.0));
  CHECK(m.at("penetration_speed") == "2 cm/s");
  CHECK(m.at("penetration_speed_m_per_s").get<double>() == Approx(0.02));
  CHECK(m.at("depth_unit") == "cm");
  CHECK(m.at("pressure_unit") == "MPascal");
  CHECK(m.at("penetrations_done") == 16);
  CHECK(m.at("sd_mpa_source") == "probes");
  CHECK(m.at("n_source") == "probes");
  const auto& names = m.at("probe_names");
  REQUIRE(names.size() == 16);
  CHECK(names.front() == "PLOT-001.1");
  CHECK(names.back() == "PLOT-001.16");
  CHECK(m.at("probes").at(0).at("position") == "N52 46.015 W002 25.678");
  // The first probe stopped after 67 readings (0..66 cm), then 15 values of -1.
  CHECK(m.at("probes").at(0).at("readings") == 67);
}

TEST_CASE("profile: Eijkelkamp probes are combined with -1 excluded and empty depths dropped",
          "[profile][eijkelkamp]") {
  // Depth 4 cm: only probe A; 5 cm: nobody (dropped). LF line ends also accepted.
  const std::string text =
      small_export({"A\tpos a\t0\t1.0\t2.0\t3.0\t4.0\t-1", "B\tpos b\t0\t2.0\t4.0\t-1\t-1\t-1",
                    "C\tpos c\t0\t3.0\t9.0\t5.0\t-1\t-1"},
                   "\n");
  const MeasuredProfile p = parse_profile(text);
  REQUIRE(p.depth_m == std::vector<double>{0.0, 0.01, 0.02, 0.03, 0.04});
  CHECK(p.n == std::vector<int>{3, 3, 3, 2, 1});
  CHECK(p.ci_mpa[1] == Approx(2.0));
  CHECK(p.sd_mpa[1] == Approx(1.0));  // {1, 2, 3}
  CHECK(p.ci_mpa[2] == Approx(5.0));
  CHECK(p.sd_mpa[2] == Approx(std::sqrt(13.0)));  // {2, 4, 9}: squares 9 + 1 + 16, / 2
  CHECK(p.ci_mpa[3] == Approx(4.0));
  CHECK(p.sd_mpa[3] == Approx(std::sqrt(2.0)));  // {3, 5}
  CHECK(p.ci_mpa[4] == Approx(4.0));
  CHECK(p.sd_mpa[4] == 0.0);  // one probe: no spread to estimate
  CHECK(p.metadata.at("cone_area_cm2").get<double>() == Approx(1.0));
  CHECK(p.metadata.at("penetration_speed_m_per_s").get<double>() == Approx(0.005));
}

TEST_CASE("profile: broken Eijkelkamp exports are refused with their line", "[profile][eijkelkamp][errors]") {
  // Header lines 1..9, marker on line 10, probes from line 11.
  SECTION("negative reading other than -1") {
    const auto e = profile_error_of([] {
      parse_eijkelkamp(small_export({"A\tp\t0\t1\t1", "B\tp\t0\t-2\t1", "C\tp\t0\t1\t1"}));
    });
    CHECK(e.line() == 12);
    CHECK_THAT(e.what(), Contains("line 12") && Contains("depth 1 cm") && Contains("negative"));
  }
  SECTION("non-numeric reading") {
    const auto e = profile_error_of([] {
      parse_eijkelkamp(small_export({"A\tp\t0\t1\t1", "B\tp\t0\t1\t1", "C\tp\t0\tx.5\t1"}));
    });
    CHECK(e.line() == 13);
    CHECK_THAT(e.what(), Contains("line 13") && Contains("'x.5' is not a number"));
  }
  SECTION("probe rows of different lengths") {
    const auto e = profile_error_of([] {
      parse_eijkelkamp(small_export({"A\tp\t0\t1\t1", "B\tp\t0\t1", "C\tp\t0\t1\t1"}));
    });
    CHECK(e.line() == 12);
    CHECK_THAT(e.what(), Contains("2 readings") && Contains("3"));
  }
  SECTION("every reading -1") {
    const auto e = profile_error_of([] {
      parse_eijkelkamp(small_export({"A\tp\t-1\t-1", "B\tp\t-1\t-1", "C\tp\t-1\t-1"}));
    });
    CHECK_THAT(e.what(), Contains("no usable depth"));
  }
  SECTION("fewer probe rows than the header announces (truncated file)") {
    const auto e = profile_error_of([] { parse_eijkelkamp(small_export({"A\tp\t0\t1", "B\tp\t0\t1"})); });
    CHECK(e.line() == 4);
    CHECK_THAT(e.what(), Contains("3 penetrations") && Contains("2 probe rows"));
  }
  SECTION("no PENETRATION DATA marker") {
    const auto e =
        profile_error_of([] { parse_eijkelkamp("Eijkelkamp Penetro Viewer\r\nSerial number : 1\r\n"); });
    CHECK_THAT(e.what(), Contains("PENETRATION DATA"));
  }
  SECTION("a stray line in the header") {
    const auto e = profile_error_of([] {
      parse_eijkelkamp("Eijkelkamp Penetro Viewer\r\nSerial number : 1\r\ngarbage\r\nPENETRATION DATA\r\n");
    });
    CHECK(e.line() == 3);
  }
}

// ------------------------------------------------------------------------------- CSV

TEST_CASE("profile: CSV with all columns, comments and CRLF", "[profile][csv]") {
  const std::string text =
      "# field series 1\r\n"
      "depth_m,ci_mpa,sd_mpa,n\r\n"
      "0.01,0.5,0.1,10\r\n"
      "\r\n"
      "# a comment between rows\r\n"
      "0.02, 0.75 ,0.2,9\r\n"
      "0.03,1e0,0.25,10\r\n";
  REQUIRE(detect_profile_format(text) == ProfileFormat::csv);
  const MeasuredProfile p = parse_profile(text);
  CHECK(p.format == "csv");
  CHECK(p.depth_m == std::vector<double>{0.01, 0.02, 0.03});
  CHECK(p.ci_mpa == std::vector<double>{0.5, 0.75, 1.0});
  CHECK(p.sd_mpa == std::vector<double>{0.1, 0.2, 0.25});
  CHECK(p.n == std::vector<int>{10, 9, 10});
  CHECK(p.metadata.at("sd_mpa_source") == "file");
  CHECK(p.metadata.at("n_source") == "file");
}

TEST_CASE("profile: CSV columns in any order, sd and n optional", "[profile][csv]") {
  const MeasuredProfile p = parse_profile_csv("ci_mpa,depth_m\n1.5,0.05\n2.5,0.10\n");
  CHECK(p.depth_m == std::vector<double>{0.05, 0.10});
  CHECK(p.ci_mpa == std::vector<double>{1.5, 2.5});
  CHECK(p.sd_mpa == std::vector<double>{0.0, 0.0});
  CHECK(p.n == std::vector<int>{1, 1});
  CHECK(p.metadata.at("sd_mpa_source") == "absent");
  CHECK(p.metadata.at("n_source") == "absent");

  const MeasuredProfile q = parse_profile_csv("n,sd_mpa,depth_m,ci_mpa\n4,0.3,0.02,1.25\n");
  CHECK(q.n == std::vector<int>{4});
  CHECK(q.sd_mpa == std::vector<double>{0.3});
  CHECK(q.depth_m == std::vector<double>{0.02});
  CHECK(q.ci_mpa == std::vector<double>{1.25});
}

TEST_CASE("profile: broken CSV files name the line and the column", "[profile][csv][errors]") {
  SECTION("non-numeric value") {
    const auto e =
        profile_error_of([] { parse_profile_csv("depth_m,ci_mpa\n0.01,1.0\n# note\n0.02,abc\n"); });
    CHECK(e.line() == 4);
    CHECK(e.field() == "ci_mpa");
    CHECK_THAT(e.what(), Contains("line 4") && Contains("ci_mpa") && Contains("'abc'"));
  }
  SECTION("inconsistent column count") {
    const auto e =
        profile_error_of([] { parse_profile_csv("depth_m,ci_mpa,sd_mpa\n0.01,1,0.1\n0.02,1.1\n"); });
    CHECK(e.line() == 3);
    CHECK_THAT(e.what(), Contains("line 3") && Contains("expected 3 fields") && Contains("found 2"));
  }
  SECTION("header only: no usable depth") {
    const auto e = profile_error_of([] { parse_profile_csv("depth_m,ci_mpa\n# nothing measured\n"); });
    CHECK_THAT(e.what(), Contains("no usable depth"));
  }
  SECTION("empty file") {
    CHECK_THROWS_AS(parse_profile_csv(""), ProfileError);
  }
  SECTION("duplicate depth") {
    const auto e = profile_error_of([] { parse_profile_csv("depth_m,ci_mpa\n0.01,1\n0.02,1\n0.02,2\n"); });
    CHECK(e.line() == 4);
    CHECK_THAT(e.what(), Contains("duplicate depth"));
  }
  SECTION("decreasing depth") {
    const auto e = profile_error_of([] { parse_profile_csv("depth_m,ci_mpa\n0.02,1\n0.01,2\n"); });
    CHECK(e.line() == 3);
    CHECK_THAT(e.what(), Contains("increase strictly"));
  }
  SECTION("negative cone index") {
    const auto e = profile_error_of([] { parse_profile_csv("depth_m,ci_mpa\n0.01,-0.5\n"); });
    CHECK(e.line() == 2);
    CHECK(e.field() == "ci_mpa");
  }
  SECTION("NaN") {
    const auto e = profile_error_of([] { parse_profile_csv("depth_m,ci_mpa\n0.01,nan\n"); });
    CHECK(e.line() == 2);
    CHECK_THAT(e.what(), Contains("not a finite number"));
  }
  SECTION("count not a whole number") {
    const auto e = profile_error_of([] { parse_profile_csv("depth_m,ci_mpa,n\n0.01,1,2.5\n"); });
    CHECK(e.field() == "n");
  }
  SECTION("unknown or missing columns") {
    const auto unknown = profile_error_of([] { parse_profile_csv("depth_m,ci_kpa\n0.01,1\n"); });
    CHECK(unknown.line() == 1);
    CHECK_THAT(unknown.what(), Contains("ci_kpa"));
    const auto missing = profile_error_of([] { parse_profile_csv("depth_m,sd_mpa\n0.01,1\n"); });
    CHECK_THAT(missing.what(), Contains("ci_mpa"));
  }
}

// ------------------------------------------------------------------------------ JSON

TEST_CASE("profile: JSON as columns and as rows", "[profile][json]") {
  const std::string columns =
      R"({"depth_m":[0.05,0.10],"ci_mpa":[1.0,2.0],"sd_mpa":[0.48,0.55],"n":[10,10]})";
  REQUIRE(detect_profile_format(columns) == ProfileFormat::json);
  const MeasuredProfile a = parse_profile(columns);
  CHECK(a.format == "json");
  CHECK(a.depth_m == std::vector<double>{0.05, 0.10});
  CHECK(a.ci_mpa == std::vector<double>{1.0, 2.0});
  CHECK(a.sd_mpa == std::vector<double>{0.48, 0.55});
  CHECK(a.n == std::vector<int>{10, 10});

  const std::string rows = R"([{"depth_m":0.05,"ci_mpa":1.0},{"depth_m":0.10,"ci_mpa":2.0}])";
  const MeasuredProfile b = parse_profile(rows);
  CHECK(b.depth_m == std::vector<double>{0.05, 0.10});
  CHECK(b.ci_mpa == std::vector<double>{1.0, 2.0});
  CHECK(b.sd_mpa == std::vector<double>{0.0, 0.0});
  CHECK(b.n == std::vector<int>{1, 1});
  CHECK(b.metadata.at("sd_mpa_source") == "absent");
}

TEST_CASE("profile: broken JSON files are located", "[profile][json][errors]") {
  SECTION("syntax error carries its line") {
    const auto e = profile_error_of([] { parse_profile_json("{\n\"depth_m\": [0.01,\n 0.02,,\n]}"); });
    CHECK(e.line() == 3);
    CHECK_THAT(e.what(), Contains("invalid JSON"));
  }
  SECTION("bad value: path and line") {
    const auto e = profile_error_of(
        [] { parse_profile_json("{\n  \"depth_m\": [0.01, 0.02],\n  \"ci_mpa\": [1.0,\n    null]\n}"); });
    CHECK(e.field() == "ci_mpa[1]");
    CHECK(e.line() == 4);
    CHECK_THAT(e.what(), Contains("line 4") && Contains("ci_mpa[1]"));
  }
  SECTION("non-monotonic rows") {
    const auto e = profile_error_of([] {
      parse_profile_json("[\n {\"depth_m\": 0.02, \"ci_mpa\": 1},\n {\"depth_m\": 0.01, \"ci_mpa\": 1}\n]");
    });
    CHECK(e.field() == "[1].depth_m");
    CHECK(e.line() == 3);
  }
  SECTION("columns of unequal length") {
    const auto e = profile_error_of([] { parse_profile_json(R"({"depth_m":[0.01,0.02],"ci_mpa":[1]})"); });
    CHECK(e.field() == "ci_mpa");
    CHECK_THAT(e.what(), Contains("1 values"));
  }
  SECTION("empty profile") {
    const auto e = profile_error_of([] { parse_profile_json(R"({"depth_m":[],"ci_mpa":[]})"); });
    CHECK_THAT(e.what(), Contains("no usable depth"));
    CHECK_THROWS_AS(parse_profile_json("[]"), ProfileError);
  }
  SECTION("sd given in some rows only") {
    CHECK_THROWS_AS(
        parse_profile_json(R"([{"depth_m":0.01,"ci_mpa":1,"sd_mpa":0.1},{"depth_m":0.02,"ci_mpa":1}])"),
        ProfileError);
  }
}

// ------------------------------------------------------------------- round trips etc.

TEST_CASE("profile: JSON and CSV writers round-trip", "[profile]") {
  const MeasuredProfile original = parse_eijkelkamp(read_file(kExportPath));

  const MeasuredProfile from_json = profile_from_json(profile_to_json(original));
  CHECK(from_json.format == "eijkelkamp");
  CHECK(from_json.depth_m == original.depth_m);
  CHECK(from_json.ci_mpa == original.ci_mpa);
  CHECK(from_json.sd_mpa == original.sd_mpa);
  CHECK(from_json.n == original.n);
  CHECK(from_json.metadata == original.metadata);

  // Through text too: what the API and the dataset table store.
  const MeasuredProfile from_text = parse_profile(profile_to_json(original).dump());
  CHECK(from_text.sd_mpa == original.sd_mpa);

  // CSV keeps every value bit for bit (shortest round-trip formatting).
  const std::string csv = profile_to_csv(original);
  CHECK(csv.rfind("# format: eijkelkamp\n", 0) == 0);
  const MeasuredProfile from_csv = parse_profile(csv);
  CHECK(from_csv.format == "csv");
  CHECK(from_csv.depth_m == original.depth_m);
  CHECK(from_csv.ci_mpa == original.ci_mpa);
  CHECK(from_csv.sd_mpa == original.sd_mpa);
  CHECK(from_csv.n == original.n);
  // The metadata comment reads back too (what the export said of its probes).
  CHECK(from_csv.metadata == original.metadata);
  // A comment that is not a JSON object is only a comment.
  CHECK(parse_profile("# metadata: not json\ndepth_m,ci_mpa\n0,1\n").metadata["sd_mpa_source"] == "absent");
  // What the diagnosis reads from the metadata is checked, naming the field.
  CHECK(profile_error_of([] {
          parse_profile("# metadata: {\"probe_lag1_correlation\": \"high\"}\ndepth_m,ci_mpa\n0,1\n");
        }).field() == "metadata.probe_lag1_correlation");
  CHECK(profile_error_of([] {
          parse_profile("# metadata: {\"probe_lag1_correlation\": 0.8, \"probe_lag_m\": 0}\ndepth_m,ci_mpa\n0,1\n");
        }).field() == "metadata.probe_lag_m");
  // A metadata line cannot claim a column the CSV lacks.
  CHECK(parse_profile("# metadata: {\"sd_mpa_source\": \"probes\"}\ndepth_m,ci_mpa\n0,1\n").metadata["sd_mpa_source"] ==
        "absent");
}

TEST_CASE("profile: format names and detection", "[profile]") {
  CHECK(profile_format_from_string("Eijkelkamp") == ProfileFormat::eijkelkamp);
  CHECK(to_string(ProfileFormat::csv) == "csv");
  CHECK_THROWS_AS(profile_format_from_string("xlsx"), ProfileError);
  CHECK(detect_profile_format("  [ {\"depth_m\": 0, \"ci_mpa\": 0} ]") == ProfileFormat::json);
  CHECK(detect_profile_format("\xEF\xBB\xBF"
                              "depth_m,ci_mpa\n") == ProfileFormat::csv);
  // A header block without the title line is still recognised by its marker.
  CHECK(detect_profile_format("Serial number : 1\r\nPENETRATION DATA\r\n") == ProfileFormat::eijkelkamp);
  // Naming the format overrides detection.
  CHECK_THROWS_AS(parse_profile("depth_m,ci_mpa\n0,1\n", ProfileFormat::json), ProfileError);
}

TEST_CASE("profile: validate_profile rejects profiles built in code", "[profile][errors]") {
  MeasuredProfile p;
  CHECK_THROWS_WITH(validate_profile(p), Contains("no usable depth"));
  p.depth_m = {0.01, 0.02};
  p.ci_mpa = {1.0, 2.0};
  p.sd_mpa = {0.0, 0.0};
  p.n = {1, 1};
  CHECK_NOTHROW(validate_profile(p));
  p.sd_mpa = {0.0};
  CHECK_THROWS_AS(validate_profile(p), ProfileError);
  p.sd_mpa = {0.0, std::numeric_limits<double>::quiet_NaN()};
  CHECK_THROWS_WITH(validate_profile(p), Contains("sd_mpa[1]"));
  p.sd_mpa = {0.0, 0.0};
  p.n = {1, 0};
  CHECK_THROWS_WITH(validate_profile(p), Contains("n[1]"));
}

TEST_CASE("profile: a missing file is a ProfileError", "[profile][errors]") {
  CHECK_THROWS_WITH(load_profile_file("/nonexistent/profile.csv"), Contains("cannot open"));
}
