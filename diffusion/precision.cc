#include "diffusion/precision.h"

#include <cpuid.h>

#include <cstdint>

#include "absl/strings/str_cat.h"

namespace walkgen {

absl::StatusOr<ConvPrecision> ParseConvPrecision(absl::string_view value, absl::string_view field) {
  if (value == "auto") return ConvPrecision::kAuto;
  if (value == "fp32") return ConvPrecision::kFloat32;
  if (value == "bf16") return ConvPrecision::kBfloat16;
  return absl::InvalidArgumentError(absl::StrCat(field, ": must be auto, fp32 or bf16, got \"", value, "\""));
}

absl::string_view ConvPrecisionName(ConvPrecision precision) {
  switch (precision) {
    case ConvPrecision::kAuto:
      return "auto";
    case ConvPrecision::kFloat32:
      return "fp32";
    case ConvPrecision::kBfloat16:
      return "bf16";
  }
  return "?";
}

bool CpuHasNativeBf16() {
  unsigned a, b, c, d;
  if (__get_cpuid_max(0, nullptr) < 7) return false;
  // The OS must save the AVX-512 registers (XCR0 bits 1, 2, 5, 6, 7), or using them faults.
  __cpuid(1, a, b, c, d);
  if ((c & (1u << 27)) == 0) return false;  // OSXSAVE
  uint32_t xcr0_lo, xcr0_hi;
  __asm__("xgetbv" : "=a"(xcr0_lo), "=d"(xcr0_hi) : "c"(0));
  if ((xcr0_lo & 0xe6) != 0xe6) return false;
  __cpuid_count(7, 0, a, b, c, d);
  const bool avx512bw_vl = (b & (1u << 30)) != 0 && (b & (1u << 31)) != 0;
  __cpuid_count(7, 1, a, b, c, d);
  const bool avx512_bf16 = (a & (1u << 5)) != 0;
  return avx512bw_vl && avx512_bf16;
}

absl::StatusOr<ConvPrecision> ResolveConvPrecision(ConvPrecision requested, bool cpu_has_bf16, absl::string_view field) {
  if (requested == ConvPrecision::kAuto) return cpu_has_bf16 ? ConvPrecision::kBfloat16 : ConvPrecision::kFloat32;
  if (requested == ConvPrecision::kBfloat16 && !cpu_has_bf16)
    return absl::FailedPreconditionError(
        absl::StrCat(field, ": bf16 needs a CPU with AVX512-BF16, and this one has none (use fp32 or auto)"));
  return requested;
}

}  // namespace walkgen
