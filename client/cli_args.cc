#include "client/cli_args.h"

namespace walkgen {

std::string ParseArgs(const CliSpec& spec, int argc, const char* const* argv, Args* args) {
  for (int i = 1; i < argc; ++i) {
    std::string a = argv[i];
    if (a == "-h") a = "--help";
    if (a == "-o") a = "--output";
    if (a.size() > 2 && a.compare(0, 2, "--") == 0) {
      std::string name = a.substr(2), value;
      bool inline_value = false;
      if (size_t eq = name.find('='); eq != std::string::npos) {
        value = name.substr(eq + 1);
        name = name.substr(0, eq);
        inline_value = true;
      }
      const bool flag = spec.global_flags.count(name) > 0 || spec.command_flags.count(name) > 0;
      bool known = spec.global_flags.count(name) > 0 || spec.global_values.count(name) > 0;
      if (!known) {
        auto it = spec.commands.find(args->command);
        known = it != spec.commands.end() && it->second.count(name) > 0;
      }
      if (!known) {
        if (args->command.empty())
          return absl::StrCat("unknown option --", name, " before the command (see walkgen --help)");
        return absl::StrCat("unknown option --", name, " for '", args->command, "' (see walkgen help ", args->command,
                            ")");
      }
      if (flag) {
        if (inline_value) return absl::StrCat("--", name, " takes no value");
      } else if (!inline_value) {
        if (i + 1 >= argc) return absl::StrCat("--", name, " needs a value");
        value = argv[++i];
      }
      if (args->values.count(name)) return absl::StrCat("--", name, " given twice");
      args->values[name] = value;
    } else if (args->command.empty()) {
      if (!spec.commands.count(a)) return absl::StrCat("unknown command '", a, "' (see walkgen --help)");
      args->command = a;
    } else {
      args->positional.push_back(a);
    }
  }
  return "";
}

}  // namespace walkgen
