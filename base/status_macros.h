// Error-propagation helpers. Abseil 20220623 (Debian 12) has no RETURN_IF_ERROR or
// ASSIGN_OR_RETURN, so walkgen carries these two.
#pragma once

#include "absl/status/status.h"
#include "absl/status/statusor.h"

#define WALKGEN_CONCAT_INNER(a, b) a##b
#define WALKGEN_CONCAT(a, b) WALKGEN_CONCAT_INNER(a, b)

#define RETURN_IF_ERROR(expr)                  \
  do {                                         \
    const ::absl::Status _walkgen_st = (expr); \
    if (!_walkgen_st.ok()) return _walkgen_st; \
  } while (0)

#define ASSIGN_OR_RETURN(lhs, expr) \
  ASSIGN_OR_RETURN_IMPL(WALKGEN_CONCAT(_walkgen_sor_, __LINE__), lhs, expr)

#define ASSIGN_OR_RETURN_IMPL(tmp, lhs, expr) \
  auto tmp = (expr);                          \
  if (!tmp.ok()) return tmp.status();         \
  lhs = std::move(tmp).value()
