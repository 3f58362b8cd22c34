// What the tables of both tasks check and list alike: the claimed orderings, and the sanity check: a learned filter whose validation score is worse than the sensor
// alone (the row with filter: sensor) is a bug to find, not a result; its row gets a warning that table.md
// lists. A Row has name, filter, kind ("filter" for a learned filter), parameters and warning.
#pragma once

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <map>
#include <string>
#include <vector>

#include "eval/belief_scores.h"
#include "eval/plots.h"
#include "experiments/table_preset.h"
#include "experiments/table_statistics.h"

namespace dnd::experiments {

// `val(row)` is the row's validation score (lower is better; NaN: none), in `unit`.
template <class Row, class Val>
void flag_rows_worse_than_sensor(std::vector<Row>& rows, Val val, const std::string& unit) {
  const auto sensor = std::find_if(rows.begin(), rows.end(), [](const Row& r) { return r.filter == "sensor"; });
  if (sensor == rows.end() || std::isnan(val(*sensor))) return;
  for (auto& r : rows) {
    if (r.kind != "filter" || r.parameters <= 0 || std::isnan(val(r)) || val(r) <= val(*sensor)) continue;
    r.warning = fmt::format("val {:.4g} {} is worse than {}'s {:.4g} {}", val(r), unit, sensor->name, val(*sensor), unit);
  }
}

// The section of table.md that lists the flagged rows; "" where none is.
template <class Row>
std::string suspect_rows_markdown(const std::vector<Row>& rows) {
  std::string lines;
  for (const auto& r : rows)
    if (!r.warning.empty()) lines += fmt::format("- ⚠ {}: {}\n", r.name, r.warning);
  return lines.empty() ? lines : "\n## Suspect rows (a bug to find, not a result)\n\n" + lines;
}

// Per run, the validation score of the row evaluated from its final jobs as its grid points were scored (no
// `set:`; the run's own filter, else the sensor alone), per fold in the table's order (mean over seeds):
// `val(row)` gives a row's. The grid section puts it beside the chosen point's, so that a run that scores
// worse at its full steps than its grid point did at a fraction of them shows.
template <class Row, class ValOf>
std::map<std::string, std::vector<double>> final_val_scores(const TablePreset& preset, const std::vector<Row>& rows,
                                                            ValOf val) {
  std::map<std::string, std::vector<double>> out;
  for (const std::string filter : {"", "sensor"}) {
    for (const auto& spec : preset.rows) {
      if (!spec.eval_overrides.empty() || spec.filter != filter) continue;
      const auto row = std::find_if(rows.begin(), rows.end(), [&](const Row& r) { return r.name == spec.name; });
      if (row != rows.end()) out.emplace(spec.run, val(*row));
    }
  }
  return out;
}

// A metric of a claim: its label in table.md and the row's scores per seed and unit.
template <class Row>
struct ClaimMetric {
  std::string label;
  SeedScores Row::*scores;
};

// A line per claim of the preset whose two rows were produced (not every row is with --rows) and per metric:
// the paired difference over seeds and `units` (experiments/table_statistics.h).
template <class Row>
std::string claim_lines(const TablePreset& preset, const std::vector<Row>& rows,
                        const std::vector<ClaimMetric<Row>>& metrics, const std::string& units) {
  const auto find = [&rows](const std::string& name) -> const Row* {
    for (const auto& r : rows)
      if (r.name == name) return &r;
    return nullptr;
  };
  std::string out;
  for (const auto& claim : preset.claims) {
    const auto* better = find(claim.better);
    const auto* worse = find(claim.worse);
    if (!better || !worse) continue;
    for (const auto& m : metrics) {
      const auto d = paired_difference((*better).*(m.scores), (*worse).*(m.scores));
      out += claim_line(claim.text(), m.label, d, units, claim_holds(d, claim.strict));
    }
  }
  return out;
}

// The preset's row specs of the rows a table produced (their names), for the runs they train.
template <class Row>
std::vector<TableRowSpec> produced_row_specs(const TablePreset& preset, const std::vector<Row>& rows) {
  std::vector<TableRowSpec> out;
  for (const auto& spec : preset.rows) {
    if (std::any_of(rows.begin(), rows.end(), [&](const Row& r) { return r.name == spec.name; })) out.push_back(spec);
  }
  return out;
}

// reliability.{csv,gp,png} in the table's folder: expected against observed coverage of every row with a
// belief; `belief(row)` is its scores (eval/belief_scores.h) over the test evaluation, `what` names what
// they score (e.g. "position").
template <class Row, class BeliefOf>
void write_reliability_plot(const TablePreset& preset, const std::vector<Row>& rows, BeliefOf belief,
                            const std::string& what) {
  std::vector<eval::PlotSeries> series;
  for (const auto& r : rows) {
    if (!r.has_belief) continue;
    const eval::BeliefScores b = belief(r);
    eval::PlotSeries s{r.name, {}, {}};
    for (size_t l = 0; l < eval::kCoverageLevels.size(); ++l) s.y.push_back(b.coverage(l));
    series.push_back(std::move(s));
  }
  if (series.empty()) return;
  eval::plot_reliability(preset.run_dir, "reliability", preset.name + " (test): coverage of the " + what + " belief",
                         {eval::kCoverageLevels.begin(), eval::kCoverageLevels.end()}, series);
}

}  // namespace dnd::experiments
