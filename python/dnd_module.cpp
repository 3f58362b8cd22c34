// The Python module `dnd` over the same code as the `dnd` executable (pybind11 and LibTorch's own tensor
// binding, so tensors pass between Python and C++ without copies): a checkpoint as its filter, the disk and
// KITTI datasets as sequences of tensors, the generators, and the config reader. Errors of the C++ side
// arrive as `dnd.Error` (a RuntimeError) with the same message. `import torch` comes first (the module does
// it), as for any extension of torch.
#include <torch/extension.h>

#include <memory>
#include <string>
#include <vector>

#include "datasets/disk_dataset.h"
#include "datasets/disk_generator.h"
#include "datasets/kitti_dataset.h"
#include "datasets/kitti_generator.h"
#include "eval/disk_eval.h"
#include "src/core/check.h"
#include "src/core/checkpoint.h"
#include "src/core/config.h"
#include "src/core/rng.h"
#include "src/filters/disk_methods.h"
#include "src/filters/filter.h"
#include "src/filters/kitti_methods.h"

namespace py = pybind11;

namespace {

// A checkpoint's filter and what it was built from.
struct LoadedFilter {
  std::string path;
  dnd::Config config;
  std::shared_ptr<dnd::Checkpoint> checkpoint;
  std::unique_ptr<dnd::filters::Filter> filter;
};

std::shared_ptr<LoadedFilter> load_filter(const std::string& path, const std::string& name, bool raw,
                                          const std::string& split,
                                          const std::vector<std::string>& overrides) {
  auto loaded = std::make_shared<LoadedFilter>();
  loaded->path = path;
  loaded->checkpoint = std::make_shared<dnd::Checkpoint>(dnd::load_checkpoint(path));
  loaded->config = dnd::parse_config(loaded->checkpoint->config_yaml, path + " [config]", overrides);
  const auto& config = loaded->config;
  switch (config.task) {
    case dnd::Task::kDisk:
      loaded->filter =
          dnd::eval::make_disk_checkpoint_filter(path, *loaded->checkpoint, config, name, raw, split);
      break;
    case dnd::Task::kKitti:
      dnd::seed_torch(config.seed);
      loaded->filter = dnd::filters::make_kitti_filter(
          name.empty() ? dnd::name_of(config.kitti.method) : name, config, loaded->checkpoint.get(), raw,
          dnd::derive_seed(config.seed, "eval/kitti"));
      break;
    default:
      throw dnd::Error(path + ": a checkpoint of task " + dnd::name_of(config.task) +
                       " has no filter (load_filter takes disk and KITTI checkpoints)");
  }
  return loaded;
}

py::dict belief_dict(const dnd::filters::Belief& b) {
  py::dict d;
  d["mean"] = b.mean;
  d["covariance"] = b.covariance.defined() ? py::cast(b.covariance) : py::none();
  d["particles"] = b.particles.defined() ? py::cast(b.particles) : py::none();
  d["log_weights"] = b.log_weights.defined() ? py::cast(b.log_weights) : py::none();
  return d;
}

py::dict disk_trajectory_dict(const dnd::datasets::DiskTrajectory& t) {
  py::dict d;
  d["index"] = t.index;
  d["frames"] = t.frames;
  d["position"] = t.position;
  d["velocity"] = t.velocity;
  d["visible"] = t.visible;
  d["occluded"] = t.occluded;
  return d;
}

}  // namespace

PYBIND11_MODULE(dnd, m) {
  py::module_::import("torch");
  m.doc() = "The DnD filter (differentiable filtering with a diffusion-model update step), from C++.";
  static py::exception<dnd::Error> error(m, "Error", PyExc_RuntimeError);
  py::register_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const dnd::Error& e) {
      error(e.what());
    } catch (const c10::Error& e) {
      PyErr_SetString(PyExc_RuntimeError, e.what_without_backtrace());
    }
  });

  py::class_<LoadedFilter, std::shared_ptr<LoadedFilter>>(m, "Filter",
                                                          "A checkpoint's filter (see dnd.load_filter).")
      .def_property_readonly("name", [](const LoadedFilter& f) { return f.filter->name(); })
      .def_property_readonly(
          "first_time", [](const LoadedFilter& f) { return f.filter->first_time(); },
          "the first time index whose row of run() is an estimate")
      .def_property_readonly("has_belief", [](const LoadedFilter& f) { return f.filter->has_belief(); })
      .def_property_readonly(
          "config", [](const LoadedFilter& f) { return dnd::to_yaml(f.config); },
          "the resolved config (YAML) the filter was built from")
      .def_property_readonly("path", [](const LoadedFilter& f) { return f.path; })
      .def(
          "reset", [](LoadedFilter& f, const torch::Tensor& initial) { f.filter->reset(initial); },
          py::arg("initial_state"),
          "starts a batch from the initial state (B, S): disk [x, y, vx, vy] at first_time (pixels, "
          "pixels/frame), KITTI the first sample's (x, y, theta, v, omega)")
      .def(
          "step",
          [](LoadedFilter& f, const torch::Tensor& observation) {
            torch::NoGradGuard no_grad;
            return belief_dict(f.filter->step(observation));
          },
          py::arg("observation"),
          "consumes one observation (B, ...) and returns the belief: a dict of mean (B, D) and, where the "
          "filter has them, covariance, particles, log_weights (else None)")
      .def(
          "run",
          [](LoadedFilter& f, const torch::Tensor& observations, const torch::Tensor& initial) {
            torch::NoGradGuard no_grad;
            return f.filter->run(observations, initial);
          },
          py::arg("observations"), py::arg("initial_state"),
          "offline over a sequence: observations (T, B, ...) -> means (T, B, D); rows before first_time hold "
          "the initial state")
      .def("__repr__",
           [](const LoadedFilter& f) { return "<dnd.Filter " + f.filter->name() + " of " + f.path + ">"; });

  m.def("load_filter", &load_filter, py::arg("path"), py::arg("filter") = "", py::arg("raw") = false,
        py::arg("split") = "val", py::arg("overrides") = std::vector<std::string>{},
        "The filter of a disk or KITTI checkpoint, as `dnd eval` builds it: its method's filter (or "
        "`filter`, e.g. 'sensor'), EMA weights unless raw, the sampling noise `dnd eval --split SPLIT` uses, "
        "config overrides (key.path=value) applied.");

  auto config =
      m.def_submodule("config", "The config reader of `dnd` (one strict YAML reader, typed fields).");
  config.def(
      "load",
      [](const std::string& path, const std::vector<std::string>& overrides) {
        return dnd::to_yaml(dnd::load_config(path, overrides));
      },
      py::arg("path"), py::arg("overrides") = std::vector<std::string>{},
      "The resolved config of a YAML file with overrides (key.path=value), as YAML text (yaml.safe_load "
      "reads "
      "it); a bad file or key raises dnd.Error naming it.");
  config.def(
      "defaults",
      [](const std::string& task) {
        return dnd::to_yaml(dnd::parse_config("{}", "defaults", {"task=" + task}));
      },
      py::arg("task") = "disk", "The built-in defaults of a task, as YAML text.");

  py::class_<dnd::datasets::DiskSequenceReader>(m, "DiskSequences",
                                                "The sequences of a generated disk split, read on demand.")
      .def(py::init<const std::string&, const std::string&>(), py::arg("dir"), py::arg("split"))
      .def("__len__", &dnd::datasets::DiskSequenceReader::size)
      .def(
          "__getitem__",
          [](const dnd::datasets::DiskSequenceReader& r, int64_t i) {
            if (i < 0) i += r.size();
            if (i < 0 || i >= r.size()) throw py::index_error("sequence index out of range");
            return disk_trajectory_dict(r.load(i));
          },
          "a dict: frames (T, 3, S, S) uint8, position and velocity (T, 2) pixels and pixels/frame, "
          "visible (T,) pixels, occluded (T,) bool")
      .def_property_readonly("frames", &dnd::datasets::DiskSequenceReader::frames)
      .def_property_readonly("image_size", &dnd::datasets::DiskSequenceReader::image_size);

  m.def(
      "kitti_sequences",
      [](const std::string& config_path, const std::vector<std::string>& overrides) {
        const auto config = dnd::load_config(config_path, overrides);
        const dnd::datasets::KittiReader reader(config.kitti.data);
        py::list out;
        for (const auto& t : reader.load_all(reader.sequences())) {
          py::dict d;
          d["name"] = t.name();
          d["frames"] = t.frames;
          d["state"] = t.state;
          d["observations"] = t.observations(0, t.length());
          out.append(d);
        }
        return out;
      },
      py::arg("config"), py::arg("overrides") = std::vector<std::string>{},
      "Every trajectory of kitti.data.dir (each camera, plain and mirrored, as training reads them): dicts "
      "of "
      "name, frames (L + 1, 3, H, W) uint8, state (L, 5) and observations (L, 6, H, W), the network's "
      "input.");

  m.def(
      "generate_disks",
      [](const std::string& config_path, const std::vector<std::string>& overrides, const std::string& split,
         bool overwrite) {
        const auto config = dnd::load_config(config_path, overrides);
        dnd::datasets::generate_disk_splits(config.disk.generator, config.seed, config.disk.data.dir, split,
                                            0, overwrite);
        return config.disk.data.dir;
      },
      py::arg("config"), py::arg("overrides") = std::vector<std::string>{}, py::arg("split") = "all",
      py::arg("overwrite") = false,
      "Writes the config's disk splits (as `dnd generate-disks`); returns the folder.");
  m.def(
      "generate_kitti",
      [](const std::string& config_path, const std::vector<std::string>& overrides, bool overwrite) {
        const auto config = dnd::load_config(config_path, overrides);
        dnd::datasets::generate_kitti(config.kitti.generator, config.seed, config.kitti.data.dir, 0,
                                      overwrite);
        return config.kitti.data.dir;
      },
      py::arg("config"), py::arg("overrides") = std::vector<std::string>{}, py::arg("overwrite") = false,
      "Writes the config's synthetic KITTI set (as `dnd generate-kitti`); returns the folder.");
  m.def(
      "passthrough", [](const torch::Tensor& t) { return t; }, py::arg("tensor"),
      "Returns the tensor it is given, through the C++ side (a check that tensors cross without copies: the "
      "result is the same tensor, at the same address).");
}
