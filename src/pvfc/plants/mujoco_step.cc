// One control period of the MuJoCo plant as an XLA FFI custom call (pvfc.plants.native).
//
// The same steps as pvfc.plants.mujoco.MujocoPlant.advance, in the same order, so that
// the compiled loop (pvfc.sim.driver.CompiledDriver) keeps MuJoCo inside one XLA
// program instead of returning to Python every period:
//   ctrl <- u; xfrc_applied(object) <- wrench (if any); mj_step2; record sensordata;
//   (substeps - 1) x { mj_step; record }; mj_step1; record the next observation.
// An unstable step (MuJoCo warns and resets its state, and with it d->time) makes the
// observation NaN, as in Python. A period with active = 0 (after the run ended or
// diverged) leaves MuJoCo untouched and returns NaN rows.
//
// Inputs: handle (u64[2]: mjModel*, mjData* of the Python objects), u (f64[nu]),
// wrench (f64[3]), clock (f64[2]: the period's index k, active). Output: f64[S+1, ns].

#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>

#include <mujoco/mujoco.h>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

static ffi::Error Advance(ffi::Buffer<ffi::U64> handle, ffi::Buffer<ffi::F64> u,
                          ffi::Buffer<ffi::F64> wrench, ffi::Buffer<ffi::F64> clock,
                          ffi::ResultBuffer<ffi::F64> out, int64_t substeps,
                          int64_t object_body, bool has_wrench) {
  const mjModel* m = reinterpret_cast<const mjModel*>(handle.typed_data()[0]);
  mjData* d = reinterpret_cast<mjData*>(handle.typed_data()[1]);
  double* o = out->typed_data();
  const int ns = m->nsensordata;
  const int64_t rows = substeps + 1;
  if (out->element_count() != static_cast<size_t>(rows * ns) ||
      u.element_count() != static_cast<size_t>(m->nu)) {
    return ffi::Error(ffi::ErrorCode::kInvalidArgument,
                      "pvfc_mujoco_advance: buffer sizes do not match the model");
  }
  const double k = clock.typed_data()[0];
  const bool active = clock.typed_data()[1] > 0.5;
  const double nan = std::numeric_limits<double>::quiet_NaN();
  if (!active) {
    for (int64_t i = 0; i < rows * ns; ++i) o[i] = nan;
    return ffi::Error::Success();
  }
  std::memcpy(d->ctrl, u.typed_data(), sizeof(double) * m->nu);
  if (has_wrench) {
    double* xf = d->xfrc_applied + 6 * object_body;
    const double* w = wrench.typed_data();
    xf[0] = w[0];
    xf[1] = w[1];
    xf[5] = w[2];
  }
  mj_step2(m, d);
  std::memcpy(o, d->sensordata, sizeof(double) * ns);
  for (int64_t j = 1; j < substeps; ++j) {
    mj_step(m, d);
    std::memcpy(o + j * ns, d->sensordata, sizeof(double) * ns);
  }
  mj_step1(m, d);
  double* obs = o + substeps * ns;
  std::memcpy(obs, d->sensordata, sizeof(double) * ns);
  // MuJoCo's reset on an unstable step sets d->time back to 0
  const double steps = (k + 1.0) * static_cast<double>(substeps);
  if (d->time < (steps - 0.5) * m->opt.timestep) {
    for (int i = 0; i < ns; ++i) obs[i] = nan;
  }
  return ffi::Error::Success();
}

XLA_FFI_DEFINE_HANDLER_SYMBOL(PvfcMujocoAdvance, Advance,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::U64>>()
                                  .Arg<ffi::Buffer<ffi::F64>>()
                                  .Arg<ffi::Buffer<ffi::F64>>()
                                  .Arg<ffi::Buffer<ffi::F64>>()
                                  .Ret<ffi::Buffer<ffi::F64>>()
                                  .Attr<int64_t>("substeps")
                                  .Attr<int64_t>("object_body")
                                  .Attr<bool>("has_wrench"));
