#include "client/pose_io.h"

#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <set>
#include <sstream>

#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "formats/gltf.h"
#include "formats/motion_json.h"
#include "motion/features.h"

namespace walkgen {

absl::StatusOr<Skeleton> SkeletonFromCatalog(const v1::Catalog& catalog) {
  if (catalog.skeleton_size() == 0) return absl::InvalidArgumentError("catalog skeleton has no joints");
  Skeleton sk;
  std::set<std::string> names;
  for (int j = 0; j < catalog.skeleton_size(); ++j) {
    const v1::SkeletonJoint& in = catalog.skeleton(j);
    if (in.name().empty()) return absl::InvalidArgumentError(absl::StrCat("catalog skeleton joint ", j, " has no name"));
    if (!names.insert(in.name()).second)
      return absl::InvalidArgumentError(absl::StrCat("catalog skeleton joint '", in.name(), "' appears twice"));
    if (in.parent() >= j || in.parent() < -1 || (j == 0) != (in.parent() == -1))
      return absl::InvalidArgumentError(absl::StrCat("catalog skeleton joint '", in.name(), "' has parent ", in.parent(),
                                                     " (only joint 0 is the root; parents precede children)"));
    Joint joint;
    joint.name = in.name();
    joint.parent = in.parent();
    joint.offset = {in.offset().x(), in.offset().y(), in.offset().z()};
    if (!std::isfinite(joint.offset.x) || !std::isfinite(joint.offset.y) || !std::isfinite(joint.offset.z))
      return absl::InvalidArgumentError(absl::StrCat("catalog skeleton joint '", in.name(), "' has a non-finite offset"));
    sk.joints.push_back(std::move(joint));
  }
  SetPoseChannelsAndEndSites(&sk);
  return sk;
}

int RootJoint(const Skeleton& skeleton) {
  const int hips = skeleton.Find("Hips");
  return hips >= 0 ? hips : 0;
}

absl::StatusOr<ClientMotion> MotionFromPoses(const Skeleton& sk,
                                             const google::protobuf::RepeatedPtrField<v1::Pose>& poses,
                                             double fps) {
  if (!(fps > 0) || !std::isfinite(fps)) return absl::InvalidArgumentError(absl::StrCat("fps must be positive; was ", fps));
  if (poses.empty()) return absl::InvalidArgumentError("the motion has no frames");
  const int n = sk.NumJoints();
  const int root = RootJoint(sk);
  // Joints above the root keep identity rotations, so the root's local translation is its
  // global position less their summed offsets.
  Vec3 above;
  for (int j = sk.joints[root].parent; j >= 0; j = sk.joints[j].parent) above = above + sk.joints[j].offset;

  ClientMotion out;
  out.clip.skeleton = sk;
  Motion& m = out.clip.motion;
  m.frame_time = 1.0 / fps;
  m.Resize(poses.size(), n);
  bool contacts = poses[0].foot_contacts_size() == 4;
  if (contacts) out.contacts.resize(static_cast<size_t>(poses.size()) * 4);
  for (int f = 0; f < poses.size(); ++f) {
    const v1::Pose& p = poses[f];
    if (p.local_rotations_size() != n)
      return absl::InvalidArgumentError(absl::StrCat("frame ", f, ": ", p.local_rotations_size(),
                                                     " local rotations for a skeleton of ", n, " joints"));
    const Vec3 rp{p.root_position().x(), p.root_position().y(), p.root_position().z()};
    if (!std::isfinite(rp.x) || !std::isfinite(rp.y) || !std::isfinite(rp.z))
      return absl::InvalidArgumentError(absl::StrCat("frame ", f, ": non-finite root position"));
    for (int j = 0; j < n; ++j) {
      m.T(f, j) = sk.joints[j].offset;
      const v1::Quaternion& q = p.local_rotations(j);
      const Quat r{q.w(), q.x(), q.y(), q.z()};
      const double norm = std::sqrt(r.w * r.w + r.x * r.x + r.y * r.y + r.z * r.z);
      if (!std::isfinite(norm) || norm < 1e-6)
        return absl::InvalidArgumentError(
            absl::StrCat("frame ", f, ": joint '", sk.joints[j].name, "' has a degenerate rotation"));
      m.R(f, j) = r.Normalized();
    }
    m.T(f, root) = rp - above;
    const int nc = p.foot_contacts_size();
    if (nc != (contacts ? 4 : 0))
      return absl::InvalidArgumentError(
          absl::StrCat("frame ", f, ": ", nc, " foot contacts (expected ", contacts ? 4 : 0, ", as in frame 0)"));
    for (int k = 0; k < nc; ++k) {
      if (!std::isfinite(p.foot_contacts(k)))
        return absl::InvalidArgumentError(absl::StrCat("frame ", f, ": non-finite foot contact"));
      out.contacts[static_cast<size_t>(f) * 4 + k] = p.foot_contacts(k);
    }
  }
  return out;
}

absl::StatusOr<ClientMotion> ClientMotionFromBvh(BvhClip clip) {
  ClientMotion out;
  absl::StatusOr<FeatureSpec> spec = FeatureSpec::ForSkeleton(clip.skeleton);
  if (spec.ok() && clip.motion.num_frames > 0) out.contacts = ContactLabels(*spec, clip.skeleton, clip.motion);
  out.clip = std::move(clip);
  return out;
}

absl::StatusOr<OutputFormat> ParseOutputFormat(absl::string_view name) {
  const std::string n = absl::AsciiStrToLower(name);
  if (n == "bvh") return OutputFormat::kBvh;
  if (n == "json") return OutputFormat::kJson;
  if (n == "csv") return OutputFormat::kCsv;
  if (n == "glb") return OutputFormat::kGlb;
  if (n == "gltf") return OutputFormat::kGltf;
  return absl::InvalidArgumentError(
      absl::StrCat("unknown format '", name, "' (expected bvh, json, csv, glb or gltf)"));
}

absl::StatusOr<OutputFormat> FormatFromPath(const std::string& path) {
  const std::string ext = std::filesystem::path(path).extension().string();
  if (ext.size() > 1) {
    absl::StatusOr<OutputFormat> f = ParseOutputFormat(absl::string_view(ext).substr(1));
    if (f.ok()) return f;
  }
  return absl::InvalidArgumentError(
      absl::StrCat("cannot tell the output format of '", path, "' (use a .bvh, .json, .csv, .glb or .gltf name, or --format)"));
}

namespace {

void AppendJsonString(std::string* out, absl::string_view s) {
  out->push_back('"');
  for (unsigned char c : s) {
    switch (c) {
      case '"': out->append("\\\""); break;
      case '\\': out->append("\\\\"); break;
      case '\n': out->append("\\n"); break;
      case '\r': out->append("\\r"); break;
      case '\t': out->append("\\t"); break;
      case '\b': out->append("\\b"); break;
      case '\f': out->append("\\f"); break;
      default:
        if (c < 0x20) {
          absl::StrAppendFormat(out, "\\u%04x", c);
        } else {
          out->push_back(static_cast<char>(c));  // UTF-8 passes through unchanged
        }
    }
  }
  out->push_back('"');
}

// JSON has no NaN or infinity; they cannot occur for validated poses, but a number must
// never make the document invalid.
void AppendNumber(std::string* out, double v) {
  if (!std::isfinite(v)) {
    out->append("null");
    return;
  }
  if (v == 0) v = 0;  // no "-0"
  absl::StrAppendFormat(out, "%.6g", v);
}

void AppendVec(std::string* out, const Vec3& v) {
  out->push_back('[');
  AppendNumber(out, v.x);
  out->push_back(',');
  AppendNumber(out, v.y);
  out->push_back(',');
  AppendNumber(out, v.z);
  out->push_back(']');
}

absl::Status ErrnoStatus(int err, absl::string_view what) {
  const std::string msg = absl::StrCat(what, ": ", std::strerror(err));
  switch (err) {
    case ENOENT:
    case ENOTDIR:
      return absl::NotFoundError(msg);
    case EACCES:
    case EPERM:
    case EROFS:
      return absl::PermissionDeniedError(msg);
    default:
      return absl::InternalError(msg);
  }
}

}  // namespace

std::string MotionToJson(const ClientMotion& motion, const MotionMetadata& meta) {
  const Skeleton& sk = motion.clip.skeleton;
  const Motion& m = motion.clip.motion;
  const int n = sk.NumJoints();
  const std::vector<Vec3> pos = JointPositions(sk, m);
  std::string out;
  out.reserve(static_cast<size_t>(m.num_frames) * n * 80 + 4096);
  out.append("{\n  \"format\": \"walkgen.motion.v1\",\n  \"fps\": ");
  AppendNumber(&out, 1.0 / m.frame_time);
  absl::StrAppend(&out, ",\n  \"frames\": ", m.num_frames, ",\n  \"joints\": ", n, ",\n");
  if (meta.header != nullptr) {
    const v1::Header& h = *meta.header;
    out.append("  \"header\": {\"content\": ");
    AppendJsonString(&out, h.content());
    absl::StrAppend(&out, ", \"content_id\": ", h.content_id(), ", \"style\": ");
    AppendJsonString(&out, h.style());
    // Seeds are 64-bit; as a string they survive JSON readers that parse numbers as doubles.
    absl::StrAppend(&out, ", \"style_id\": ", h.style_id(), ", \"seed\": \"", h.seed(), "\", \"sampler\": ");
    AppendJsonString(&out, v1::Sampler_Name(h.sampler()));
    absl::StrAppend(&out, ", \"steps\": ", h.steps(), ", \"guidance\": ");
    AppendNumber(&out, h.guidance());
    out.append(", \"strength\": ");
    AppendNumber(&out, h.strength());
    out.append(", \"model_version\": ");
    AppendJsonString(&out, h.model_version());
    out.append("},\n");
  }
  out.append("  \"skeleton\": [\n");
  for (int j = 0; j < n; ++j) {
    out.append("    {\"name\": ");
    AppendJsonString(&out, sk.joints[j].name);
    absl::StrAppend(&out, ", \"parent\": ", sk.joints[j].parent, ", \"offset\": ");
    AppendVec(&out, sk.joints[j].offset);
    out.append(j + 1 < n ? "},\n" : "}\n");
  }
  out.append("  ],\n  \"frames_data\": [\n");
  const int root = RootJoint(sk);
  for (int f = 0; f < m.num_frames; ++f) {
    absl::StrAppend(&out, "    {\"frame\": ", f, ", \"root_position\": ");
    AppendVec(&out, pos[static_cast<size_t>(f) * n + root]);
    out.append(",\n     \"rotations\": [");
    for (int j = 0; j < n; ++j) {
      const Quat& q = m.R(f, j);
      if (j) out.push_back(',');
      out.push_back('[');
      AppendNumber(&out, q.w);
      out.push_back(',');
      AppendNumber(&out, q.x);
      out.push_back(',');
      AppendNumber(&out, q.y);
      out.push_back(',');
      AppendNumber(&out, q.z);
      out.push_back(']');
    }
    out.append("],\n     \"positions\": [");
    for (int j = 0; j < n; ++j) {
      if (j) out.push_back(',');
      AppendVec(&out, pos[static_cast<size_t>(f) * n + j]);
    }
    out.push_back(']');
    if (!motion.contacts.empty()) {
      out.append(",\n     \"foot_contacts\": [");
      for (int k = 0; k < 4; ++k) {
        if (k) out.push_back(',');
        AppendNumber(&out, motion.contacts[static_cast<size_t>(f) * 4 + k]);
      }
      out.push_back(']');
    }
    out.append(f + 1 < m.num_frames ? "},\n" : "}\n");
  }
  out.append("  ]\n}\n");
  return out;
}

std::string MotionToCsv(const ClientMotion& motion) {
  const Skeleton& sk = motion.clip.skeleton;
  const Motion& m = motion.clip.motion;
  const int n = sk.NumJoints();
  const std::vector<Vec3> pos = JointPositions(sk, m);
  std::vector<std::string> names(n);
  for (int j = 0; j < n; ++j) {
    const std::string& name = sk.joints[j].name;
    if (name.find_first_of(",\"\r\n") == std::string::npos) {
      names[j] = name;
    } else {
      std::string q = "\"";
      for (char c : name) {
        if (c == '"') q.push_back('"');
        q.push_back(c);
      }
      names[j] = q + "\"";
    }
  }
  std::string out = "frame,time,joint,x,y,z\n";
  out.reserve(static_cast<size_t>(m.num_frames) * n * 48 + out.size());
  for (int f = 0; f < m.num_frames; ++f) {
    for (int j = 0; j < n; ++j) {
      const Vec3& p = pos[static_cast<size_t>(f) * n + j];
      absl::StrAppendFormat(&out, "%d,%.6g,%s,%.6g,%.6g,%.6g\n", f, f * m.frame_time, names[j], p.x, p.y, p.z);
    }
  }
  return out;
}

absl::Status WriteTextFile(const std::string& path, absl::string_view data) {
  const std::string tmp = absl::StrCat(path, ".tmp.", getpid());
  FILE* file = std::fopen(tmp.c_str(), "wb");
  if (file == nullptr) return ErrnoStatus(errno, absl::StrCat("cannot write ", path));
  const size_t written = std::fwrite(data.data(), 1, data.size(), file);
  const int write_err = written == data.size() ? 0 : errno;
  if (std::fclose(file) != 0 || write_err != 0) {
    const int err = write_err ? write_err : errno;
    std::remove(tmp.c_str());
    return ErrnoStatus(err, absl::StrCat("cannot write ", path));
  }
  if (std::rename(tmp.c_str(), path.c_str()) != 0) {
    const int err = errno;
    std::remove(tmp.c_str());
    return ErrnoStatus(err, absl::StrCat("cannot write ", path));
  }
  return absl::OkStatus();
}

namespace {

// The animation is named after the request ("walk-turn-left elderly"), as an engine lists it.
formats::GltfOptions GltfOptionsFor(const MotionMetadata& meta) {
  formats::GltfOptions o;
  if (meta.header != nullptr && !meta.header->content().empty())
    o.animation_name = absl::StrCat(meta.header->content(), " ", meta.header->style());
  if (meta.header != nullptr && !meta.header->model_version().empty())
    o.generator = absl::StrCat("walkgen (model ", meta.header->model_version(), ")");
  return o;
}

}  // namespace

absl::Status WriteMotionFile(const std::string& path, OutputFormat format, const ClientMotion& motion,
                             const MotionMetadata& meta) {
  switch (format) {
    case OutputFormat::kBvh:
      return WriteTextFile(path, WriteBvh(motion.clip));
    case OutputFormat::kJson:
      return WriteTextFile(path, MotionToJson(motion, meta));
    case OutputFormat::kCsv:
      return WriteTextFile(path, MotionToCsv(motion));
    case OutputFormat::kGlb: {
      absl::StatusOr<std::string> glb = formats::ClipToGlb(motion.clip, GltfOptionsFor(meta));
      if (!glb.ok())
        return absl::Status(glb.status().code(), absl::StrCat("cannot write ", path, ": ", glb.status().message()));
      return WriteTextFile(path, *glb);
    }
    case OutputFormat::kGltf: {
      // The .bin goes first: a .gltf never names a buffer that is not there.
      const std::filesystem::path p(path);
      const std::string bin = p.stem().string() + ".bin";
      absl::StatusOr<formats::GltfFiles> files = formats::ClipToGltf(motion.clip, bin, GltfOptionsFor(meta));
      if (!files.ok())
        return absl::Status(files.status().code(), absl::StrCat("cannot write ", path, ": ", files.status().message()));
      if (absl::Status st = WriteTextFile((p.parent_path() / bin).string(), files->bin); !st.ok()) return st;
      return WriteTextFile(path, files->json);
    }
  }
  return absl::InternalError("unknown output format");
}

absl::StatusOr<ClientMotion> ReadMotionFile(const std::string& path) {
  const std::string ext = absl::AsciiStrToLower(std::filesystem::path(path).extension().string());
  if (ext == ".bvh") {
    absl::StatusOr<BvhClip> clip = ReadBvhFile(path);
    if (!clip.ok()) return clip.status();
    return ClientMotionFromBvh(*std::move(clip));
  }
  if (ext != ".json")
    return absl::InvalidArgumentError(absl::StrCat(path, ": cannot tell its format (a .bvh or .json motion)"));
  std::ifstream in(path, std::ios::binary);
  // Errors name the path alone, as ReadBvhFile's do; callers say what they were doing.
  if (!in) return ErrnoStatus(errno, path);
  std::ostringstream text;
  text << in.rdbuf();
  if (in.bad()) return absl::InternalError(absl::StrCat(path, ": read error"));
  absl::StatusOr<formats::MotionWithContacts> m = formats::ParseMotionJson(text.str());
  if (!m.ok()) return absl::Status(m.status().code(), absl::StrCat(path, ": ", m.status().message()));
  ClientMotion out;
  out.clip = std::move(m->clip);
  out.contacts = std::move(m->contacts);
  return out;
}

absl::Status CheckWritable(const std::string& path) {
  if (path.empty()) return absl::InvalidArgumentError("output path is empty");
  struct stat st;
  if (::stat(path.c_str(), &st) == 0) {
    if (S_ISDIR(st.st_mode)) return absl::InvalidArgumentError(absl::StrCat("cannot write ", path, ": it is a folder"));
    if (::access(path.c_str(), W_OK) != 0) return ErrnoStatus(errno, absl::StrCat("cannot write ", path));
    return absl::OkStatus();
  }
  std::string dir = std::filesystem::path(path).parent_path().string();
  if (dir.empty()) dir = ".";
  if (::stat(dir.c_str(), &st) != 0) return ErrnoStatus(errno, absl::StrCat("cannot write ", path, " (folder ", dir, ")"));
  if (!S_ISDIR(st.st_mode))
    return absl::NotFoundError(absl::StrCat("cannot write ", path, ": ", dir, " is not a folder"));
  if (::access(dir.c_str(), W_OK) != 0) return ErrnoStatus(errno, absl::StrCat("cannot write ", path, " (folder ", dir, ")"));
  return absl::OkStatus();
}

}  // namespace walkgen
