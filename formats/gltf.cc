#include "formats/gltf.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstring>
#include <exception>
#include <sstream>

#include <nlohmann/json.hpp>
#include <tiny_gltf.h>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "formats/naming.h"

namespace walkgen::formats {
namespace {

using internal::IsHead;
using internal::Utf8Name;
using internal::SideOf;

constexpr int kArrayBuffer = 34962;         // GL_ARRAY_BUFFER
constexpr int kElementArrayBuffer = 34963;  // GL_ELEMENT_ARRAY_BUFFER

bool Finite(const Vec3& v) { return std::isfinite(v.x) && std::isfinite(v.y) && std::isfinite(v.z); }

// Appends raw little-endian values to the one buffer, 4-byte aligned, as a buffer view.
class BufferWriter {
 public:
  explicit BufferWriter(tinygltf::Model* model) : model_(model) {}

  template <typename T>
  int View(const std::vector<T>& values, int target) {
    std::vector<unsigned char>& data = model_->buffers[0].data;
    while (data.size() % 4) data.push_back(0);
    tinygltf::BufferView view;
    view.buffer = 0;
    view.byteOffset = data.size();
    view.byteLength = values.size() * sizeof(T);
    if (target) view.target = target;
    const size_t at = data.size();
    data.resize(at + view.byteLength);
    if (view.byteLength) std::memcpy(data.data() + at, values.data(), view.byteLength);
    model_->bufferViews.push_back(view);
    return static_cast<int>(model_->bufferViews.size()) - 1;
  }

  // Float accessor of `type` (TINYGLTF_TYPE_*) with `width` components per element; min and
  // max are recorded when asked (POSITION and animation inputs require them).
  int Floats(const std::vector<float>& values, int type, int width, int target, bool bounds) {
    tinygltf::Accessor a;
    a.bufferView = View(values, target);
    a.componentType = TINYGLTF_COMPONENT_TYPE_FLOAT;
    a.type = type;
    a.count = values.size() / width;
    if (bounds) {
      a.minValues.assign(width, std::numeric_limits<double>::infinity());
      a.maxValues.assign(width, -std::numeric_limits<double>::infinity());
      for (size_t i = 0; i < values.size(); ++i) {
        a.minValues[i % width] = std::min<double>(a.minValues[i % width], values[i]);
        a.maxValues[i % width] = std::max<double>(a.maxValues[i % width], values[i]);
      }
    }
    model_->accessors.push_back(a);
    return static_cast<int>(model_->accessors.size()) - 1;
  }

  template <typename T>
  int Integers(const std::vector<T>& values, int component_type, int type, int width, int target) {
    tinygltf::Accessor a;
    a.bufferView = View(values, target);
    a.componentType = component_type;
    a.type = type;
    a.count = values.size() / width;
    model_->accessors.push_back(a);
    return static_cast<int>(model_->accessors.size()) - 1;
  }

 private:
  tinygltf::Model* model_;
};

// Column-major 4x4 (glTF's layout) of the rigid transform x -> R x + t.
std::vector<float> RigidMatrix(const Quat& r, const Vec3& t) {
  const Mat3 m = ToMatrix(r);
  std::vector<float> out(16, 0.0f);
  for (int col = 0; col < 3; ++col)
    for (int row = 0; row < 3; ++row) out[col * 4 + row] = static_cast<float>(m[row][col]);
  out[12] = static_cast<float>(t.x);
  out[13] = static_cast<float>(t.y);
  out[14] = static_cast<float>(t.z);
  out[15] = 1.0f;
  return out;
}

// One primitive's worth of boxes, every vertex bound to one joint with weight 1.
struct BoxMesh {
  std::vector<float> positions, normals;
  std::vector<uint16_t> joints;
  std::vector<float> weights;
  std::vector<uint32_t> indices;

  // A box from `a` to `b` (metres, bind pose), `width` across, bound to `joint`.
  void AddBox(const Vec3& a, const Vec3& b, double width, int joint) {
    Vec3 d = b - a;
    const double len = d.Norm();
    if (len < 1e-6) return;
    d = d * (1.0 / len);
    // Any axis not parallel to the bone gives the box's sides.
    const Vec3 helper = std::abs(d.y) < 0.9 ? Vec3{0, 1, 0} : Vec3{1, 0, 0};
    Vec3 u = d.Cross(helper);
    u = u * (1.0 / u.Norm());
    const Vec3 v = d.Cross(u);
    const double h = width / 2;
    const Vec3 axes[3] = {u, v, d};
    const Vec3 centre = (a + b) * 0.5;
    const double half[3] = {h, h, len / 2};
    // Six faces, four vertices each (flat normals), two triangles each, counter-clockwise
    // seen from outside.
    for (int axis = 0; axis < 3; ++axis) {
      for (int sign : {1, -1}) {
        const Vec3 n = axes[axis] * sign;
        const Vec3 s = axes[(axis + 1) % 3] * half[(axis + 1) % 3];
        const Vec3 t = axes[(axis + 2) % 3] * half[(axis + 2) % 3] * sign;
        const Vec3 c = centre + n * half[axis];
        const uint32_t base = static_cast<uint32_t>(positions.size() / 3);
        for (const Vec3& p : {c - s - t, c + s - t, c + s + t, c - s + t}) {
          positions.insert(positions.end(), {static_cast<float>(p.x), static_cast<float>(p.y), static_cast<float>(p.z)});
          normals.insert(normals.end(), {static_cast<float>(n.x), static_cast<float>(n.y), static_cast<float>(n.z)});
          joints.insert(joints.end(), {static_cast<uint16_t>(joint), 0, 0, 0});
          weights.insert(weights.end(), {1.0f, 0.0f, 0.0f, 0.0f});
        }
        indices.insert(indices.end(), {base, base + 1, base + 2, base, base + 2, base + 3});
      }
    }
  }
};

double Clamp(double v, double lo, double hi) { return std::max(lo, std::min(hi, v)); }

absl::StatusOr<tinygltf::Model> BuildModel(const BvhClip& clip, const GltfOptions& options) {
  if (absl::Status st = CheckClipForExport(clip); !st.ok()) return st;
  const Skeleton& sk = clip.skeleton;
  const Motion& m = clip.motion;
  const int n = sk.NumJoints();
  const int frames = m.num_frames;
  const int root = GltfRootJoint(sk);

  tinygltf::Model model;
  model.asset.version = "2.0";
  model.asset.generator = options.generator;
  model.buffers.emplace_back();
  BufferWriter buf(&model);

  // Rotations as unit quaternions in one hemisphere from frame to frame: slerp between q
  // and -q (the same rotation) would spin the long way round.
  std::vector<Quat> rot(static_cast<size_t>(frames) * n);
  for (int j = 0; j < n; ++j) {
    for (int f = 0; f < frames; ++f) {
      Quat q = m.R(f, j).Normalized();
      if (f > 0) {
        const Quat& p = rot[static_cast<size_t>(f - 1) * n + j];
        if (p.w * q.w + p.x * q.x + p.y * q.y + p.z * q.z < 0) q = {-q.w, -q.x, -q.y, -q.z};
      }
      rot[static_cast<size_t>(f) * n + j] = q;
    }
  }

  // Joint nodes: node j is joint j. Their own TRS is the bind pose (the first frame).
  std::vector<std::vector<int>> children(n);
  for (int j = 0; j < n; ++j)
    if (sk.joints[j].parent >= 0) children[sk.joints[j].parent].push_back(j);
  for (int j = 0; j < n; ++j) {
    tinygltf::Node node;
    node.name = Utf8Name(sk.joints[j].name);
    const Vec3 t = m.T(0, j) * kCmToMetres;
    node.translation = {t.x, t.y, t.z};
    const Quat& q = rot[j];
    node.rotation = {q.x, q.y, q.z, q.w};
    node.children = children[j];
    model.nodes.push_back(node);
  }

  // Bind pose globals (metres) for the inverse bind matrices and the mesh.
  Motion first = m;
  first.num_frames = 1;
  first.translations.assign(m.translations.begin(), m.translations.begin() + n);
  first.rotations.assign(rot.begin(), rot.begin() + n);
  GlobalPose bind;
  ForwardKinematics(sk, first, 0, &bind);
  std::vector<Vec3> gp(n);
  for (int j = 0; j < n; ++j) gp[j] = bind.positions[j] * kCmToMetres;

  tinygltf::Skin skin;
  skin.name = "skeleton";
  for (int j = 0; j < n; ++j) skin.joints.push_back(j);
  int top = 0;
  while (sk.joints[top].parent >= 0) top = sk.joints[top].parent;
  skin.skeleton = top;
  std::vector<float> ibm;
  for (int j = 0; j < n; ++j) {
    const Quat inv = bind.rotations[j].Normalized().Conjugate();
    const std::vector<float> mat = RigidMatrix(inv, inv.Rotate(gp[j]) * -1.0);
    ibm.insert(ibm.end(), mat.begin(), mat.end());
  }
  skin.inverseBindMatrices = buf.Floats(ibm, TINYGLTF_TYPE_MAT4, 16, 0, false);
  model.skins.push_back(skin);

  std::vector<int> scene_nodes;
  for (int j = 0; j < n; ++j)
    if (sk.joints[j].parent < 0) scene_nodes.push_back(j);

  if (options.mesh) {
    BoxMesh parts[3];  // centre, left, right
    const double kMinWidth = 0.03, kMaxWidth = 0.09;
    for (int j = 0; j < n; ++j) {
      const int p = sk.joints[j].parent;
      // Bones inside the body only: the root joint's own offset is where the capture stood.
      if (p < 0 || !sk.IsAncestor(root, p)) continue;
      const double len = (gp[j] - gp[p]).Norm();
      parts[static_cast<int>(SideOf(sk.joints[j].name))].AddBox(gp[p], gp[j], Clamp(0.28 * len, kMinWidth, kMaxWidth), p);
    }
    for (int j = 0; j < n; ++j) {
      if (!children[j].empty() || !sk.IsAncestor(root, j)) continue;
      BoxMesh& part = parts[static_cast<int>(SideOf(sk.joints[j].name))];
      const int p = sk.joints[j].parent;
      const Vec3 end_site = bind.rotations[j].Rotate(sk.joints[j].end_site) * kCmToMetres;
      if (sk.joints[j].has_end_site && end_site.Norm() > 1e-3) {
        part.AddBox(gp[j], gp[j] + end_site, Clamp(0.28 * end_site.Norm(), kMinWidth, kMaxWidth), j);
        continue;
      }
      if (p < 0) continue;
      // A leaf without an end site (the dataset's head, hands, toes): a tip continuing the
      // parent bone, head-sized for a head.
      Vec3 dir = gp[j] - gp[p];
      const double plen = dir.Norm();
      if (plen < 1e-6) continue;
      dir = dir * (1.0 / plen);
      const bool head = IsHead(sk.joints[j].name);
      const double len = head ? 0.2 : Clamp(0.35 * plen, 0.03, 0.1);
      const double width = head ? 0.16 : Clamp(0.28 * plen, kMinWidth, kMaxWidth);
      part.AddBox(gp[j], gp[j] + dir * len, width, j);
    }

    const double colours[3][4] = {{0.78, 0.76, 0.72, 1}, {0.20, 0.45, 0.90, 1}, {0.88, 0.25, 0.22, 1}};
    const char* names[3] = {"centre", "left", "right"};
    tinygltf::Mesh mesh;
    mesh.name = "figure";
    for (int s = 0; s < 3; ++s) {
      const BoxMesh& part = parts[s];
      if (part.indices.empty()) continue;
      tinygltf::Material mat;
      mat.name = names[s];
      mat.pbrMetallicRoughness.baseColorFactor = {colours[s][0], colours[s][1], colours[s][2], colours[s][3]};
      mat.pbrMetallicRoughness.metallicFactor = 0.0;
      mat.pbrMetallicRoughness.roughnessFactor = 0.8;
      model.materials.push_back(mat);
      tinygltf::Primitive prim;
      prim.mode = TINYGLTF_MODE_TRIANGLES;
      prim.material = static_cast<int>(model.materials.size()) - 1;
      prim.attributes["POSITION"] = buf.Floats(part.positions, TINYGLTF_TYPE_VEC3, 3, kArrayBuffer, true);
      prim.attributes["NORMAL"] = buf.Floats(part.normals, TINYGLTF_TYPE_VEC3, 3, kArrayBuffer, false);
      prim.attributes["JOINTS_0"] = buf.Integers(part.joints, TINYGLTF_COMPONENT_TYPE_UNSIGNED_SHORT,
                                                 TINYGLTF_TYPE_VEC4, 4, kArrayBuffer);
      prim.attributes["WEIGHTS_0"] = buf.Floats(part.weights, TINYGLTF_TYPE_VEC4, 4, kArrayBuffer, false);
      prim.indices = buf.Integers(part.indices, TINYGLTF_COMPONENT_TYPE_UNSIGNED_INT, TINYGLTF_TYPE_SCALAR, 1,
                                  kElementArrayBuffer);
      mesh.primitives.push_back(prim);
    }
    if (!mesh.primitives.empty()) {
      model.meshes.push_back(mesh);
      // The skinned mesh node sits at the scene root untransformed, as the spec advises
      // (a skinned mesh ignores its node's transform).
      tinygltf::Node node;
      node.name = "figure";
      node.mesh = 0;
      node.skin = 0;
      model.nodes.push_back(node);
      scene_nodes.push_back(static_cast<int>(model.nodes.size()) - 1);
    }
  }

  // The animation: one time accessor shared by every sampler.
  tinygltf::Animation anim;
  anim.name = options.animation_name;
  std::vector<float> times(frames);
  for (int f = 0; f < frames; ++f) times[f] = static_cast<float>(f * m.frame_time);
  const int input = buf.Floats(times, TINYGLTF_TYPE_SCALAR, 1, 0, true);
  auto add_channel = [&](int node, const char* path, const std::vector<float>& values, int type, int width) {
    tinygltf::AnimationSampler sampler;
    sampler.input = input;
    sampler.output = buf.Floats(values, type, width, 0, false);
    sampler.interpolation = "LINEAR";
    anim.samplers.push_back(sampler);
    tinygltf::AnimationChannel channel;
    channel.sampler = static_cast<int>(anim.samplers.size()) - 1;
    channel.target_node = node;
    channel.target_path = path;
    anim.channels.push_back(channel);
  };
  for (int j = 0; j < n; ++j) {
    bool moves = j == root;
    for (int f = 1; f < frames && !moves; ++f) moves = (m.T(f, j) - m.T(0, j)).Norm() > 1e-4;
    if (moves) {
      std::vector<float> values;
      values.reserve(static_cast<size_t>(frames) * 3);
      for (int f = 0; f < frames; ++f) {
        const Vec3 t = m.T(f, j) * kCmToMetres;
        values.insert(values.end(), {static_cast<float>(t.x), static_cast<float>(t.y), static_cast<float>(t.z)});
      }
      add_channel(j, "translation", values, TINYGLTF_TYPE_VEC3, 3);
    }
    std::vector<float> values;
    values.reserve(static_cast<size_t>(frames) * 4);
    for (int f = 0; f < frames; ++f) {
      const Quat& q = rot[static_cast<size_t>(f) * n + j];
      values.insert(values.end(), {static_cast<float>(q.x), static_cast<float>(q.y), static_cast<float>(q.z),
                                   static_cast<float>(q.w)});
    }
    add_channel(j, "rotation", values, TINYGLTF_TYPE_VEC4, 4);
  }
  model.animations.push_back(anim);

  tinygltf::Scene scene;
  scene.name = options.animation_name;
  scene.nodes = scene_nodes;
  model.scenes.push_back(scene);
  model.defaultScene = 0;
  return model;
}

absl::StatusOr<std::string> Serialize(const tinygltf::Model& model, bool binary) {
  std::ostringstream out;
  tinygltf::TinyGLTF writer;
  try {
    if (!writer.WriteGltfSceneToStream(&model, out, /*prettyPrint=*/!binary, binary))
      return absl::InternalError("glTF: the writer failed");
  } catch (const std::exception& e) {  // nlohmann reports bad strings by throwing
    return absl::InternalError(absl::StrCat("glTF: ", e.what()));
  }
  return out.str();
}

}  // namespace

int GltfRootJoint(const Skeleton& skeleton) {
  const int hips = skeleton.Find("Hips");
  return hips >= 0 ? hips : 0;
}

absl::Status CheckClipForExport(const BvhClip& clip) {
  const Skeleton& sk = clip.skeleton;
  const Motion& m = clip.motion;
  if (sk.NumJoints() == 0) return absl::InvalidArgumentError("the skeleton has no joints");
  if (sk.NumJoints() > 65535) return absl::InvalidArgumentError("more than 65535 joints");
  if (m.num_frames <= 0) return absl::InvalidArgumentError("the clip has no frames");
  if (!std::isfinite(m.frame_time) || !(m.frame_time > 0))
    return absl::InvalidArgumentError(absl::StrCat("frame time must be positive and finite; was ", m.frame_time));
  if (m.num_joints != sk.NumJoints() || m.translations.size() != static_cast<size_t>(m.num_frames) * m.num_joints ||
      m.rotations.size() != m.translations.size())
    return absl::InvalidArgumentError(absl::StrCat("the motion has ", m.num_joints, " joints; the skeleton ",
                                                   sk.NumJoints()));
  for (int j = 0; j < sk.NumJoints(); ++j) {
    const Joint& joint = sk.joints[j];
    if (joint.parent >= j || joint.parent < -1)
      return absl::InvalidArgumentError(absl::StrCat("joint ", j, ": parent ", joint.parent, " does not precede it"));
    if (!Finite(joint.offset) || !Finite(joint.end_site))
      return absl::InvalidArgumentError(absl::StrCat("joint ", j, ": non-finite offset"));
  }
  for (int f = 0; f < m.num_frames; ++f) {
    for (int j = 0; j < sk.NumJoints(); ++j) {
      const Quat& q = m.R(f, j);
      const double norm = std::sqrt(q.w * q.w + q.x * q.x + q.y * q.y + q.z * q.z);
      if (!Finite(m.T(f, j)) || !std::isfinite(norm) || norm < 1e-6)
        return absl::InvalidArgumentError(absl::StrCat("frame ", f, ", joint ", j, ": ",
                                                       Finite(m.T(f, j)) ? "degenerate or non-finite rotation"
                                                                         : "non-finite translation"));
    }
  }
  return absl::OkStatus();
}

absl::StatusOr<std::string> ClipToGlb(const BvhClip& clip, const GltfOptions& options) {
  absl::StatusOr<tinygltf::Model> model = BuildModel(clip, options);
  if (!model.ok()) return model.status();
  return Serialize(*model, /*binary=*/true);
}

absl::StatusOr<GltfFiles> ClipToGltf(const BvhClip& clip, const std::string& bin_uri, const GltfOptions& options) {
  absl::StatusOr<tinygltf::Model> model = BuildModel(clip, options);
  if (!model.ok()) return model.status();
  GltfFiles out;
  out.bin.assign(model->buffers[0].data.begin(), model->buffers[0].data.end());
  // tinygltf's text writer embeds the buffer as a data URI; point it at the .bin instead.
  absl::StatusOr<std::string> text = Serialize(*model, /*binary=*/false);
  if (!text.ok()) return text.status();
  try {
    nlohmann::json doc = nlohmann::json::parse(*text);
    doc["buffers"][0]["uri"] = bin_uri;
    out.json = doc.dump(1) + "\n";
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat("glTF: ", e.what()));
  }
  return out;
}

}  // namespace walkgen::formats
