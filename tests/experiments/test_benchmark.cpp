// dnd bench's derived numbers (steps/s, speed-up over the reference's way, the parts of a step, items/s,
// peak memory) from rows of known times, and the peak-memory probe on an allocation of known size.
#include <catch2/catch.hpp>
#include <nlohmann/json.hpp>

#include <cstring>
#include <memory>

#include "experiments/benchmark.h"
#include "src/core/runtime.h"

using Catch::Matchers::Contains;
using Catch::Matchers::WithinAbs;

namespace {
dnd::experiments::BenchResult row(const std::string& name, double ms, int64_t items = 0, const std::string& item = "",
                           double peak_mib = 0) {
  dnd::experiments::BenchResult r;
  r.name = name;
  r.median_ms = r.min_ms = ms;
  r.calls = 5;
  r.items_per_call = items;
  r.item = item;
  r.peak_mib = peak_mib;
  // A filter row's K, as dnd bench sets it: filter_step_b1_kK[_...] and reference_step_b1_kK.
  for (const int64_t k : {5, 10}) {
    for (const std::string prefix : {"filter_step_b1_k", "reference_step_b1_k"}) {
      const std::string stem = prefix + std::to_string(k);
      if (name == stem || name.rfind(stem + "_", 0) == 0) {
        r.filter_step = true;
        r.diffusion_steps = k;
      }
    }
  }
  return r;
}
}  // namespace

TEST_CASE("bench: summary, JSON and the peak-memory probe", "[bench]") {
  const std::vector<dnd::experiments::BenchResult> results{
      row("sensor_encode_image_b1", 3.0),     row("heatmap_token_lookup_b1", 0.5),
      row("sensor_aggregate_b1", 1.5),        row("unet_call_b1", 0.2),
      row("filter_step_b1_k10", 10.0),        row("filter_step_b1_k10_table", 8.0),
      row("reference_step_b1_k10", 50.0),     row("filter_step_b1_k5", 4.0),
      row("reference_step_b1_k5", 40.0),      row("train_step_stage1", 2000.0, 94, "samples", 5017.6),
      row("data_load_trajectory", 4.0, 1, "trajectories")};
  const std::string summary = dnd::experiments::bench_summary(results);
  SECTION("steps/s and the ratio over the reference's way at the same K") {
    // 1000 / 10 ms = 100 steps/s, 50 / 10 = 5x; at K = 5: 250 steps/s, 40 / 4 = 10x.
    CHECK_THAT(summary, Contains("100.0 steps/s"));
    CHECK_THAT(summary, Contains("5.0x the reference's way"));
    CHECK_THAT(summary, Contains("250.0 steps/s"));
    CHECK_THAT(summary, Contains("10.0x the reference's way"));
    CHECK_THAT(summary, Contains("6.2x the reference's way"));  // the table step: 50 / 8
  }
  SECTION("the parts of the table step: 8 - (3 + 0.5 + 1.5 + 10 x 0.2) = 1 ms of rest") {
    CHECK_THAT(summary, Contains("10 U-Net calls 2.000 ms, rest 1.000 ms"));
  }
  SECTION("items per second and the peak") {
    CHECK_THAT(summary, Contains("47.0 samples/s"));         // 94 / 2 s
    CHECK_THAT(summary, Contains("250.0 trajectories/s"));   // 1 / 4 ms
    CHECK_THAT(summary, Contains("peak resident memory 4.90 GiB"));  // 5017.6 / 1024
  }
  SECTION("JSON carries the same numbers") {
    const auto json = nlohmann::json::parse(dnd::experiments::bench_json(results, "threads=1"));
    const auto& rows = json.at("results");
    REQUIRE(rows.size() == results.size());
    CHECK_THAT(rows[4].at("steps_per_s").get<double>(), WithinAbs(100.0, 1e-9));
    CHECK_THAT(rows[9].at("items_per_s").get<double>(), WithinAbs(47.0, 1e-9));
    CHECK_THAT(rows[9].at("peak_rss_mib").get<double>(), WithinAbs(5017.6, 1e-9));
    CHECK(rows[9].at("item") == "samples");
    CHECK_FALSE(rows[0].contains("steps_per_s"));
  }
  SECTION("peak resident memory after a reset measures what was touched since") {
    dnd::reset_peak_resident();
    const double before = dnd::peak_resident_mib();
    REQUIRE(before > 0);
    {
      constexpr size_t bytes = size_t{256} << 20;
      std::unique_ptr<char[]> block(new char[bytes]);
      std::memset(block.get(), 1, bytes);  // touched, so resident
      CHECK(block[bytes - 1] == 1);
    }
    const double after = dnd::peak_resident_mib();
    CHECK(after - before >= 250);
    CHECK(after - before < 400);
    dnd::reset_peak_resident();  // the block was freed and released: the peak restarts near where it began
    CHECK(dnd::peak_resident_mib() < after - 200);
  }
}
