// Reads our glTF back the way an engine would: tinygltf parses the container, and the pose
// at a keyframe is the nodes' TRS with the animation's channel values substituted, pushed
// through the node hierarchy. Shared by the glTF and client tests.
#pragma once

#include <cstring>
#include <functional>
#include <map>
#include <string>
#include <vector>

#include <tiny_gltf.h>

#include "gtest/gtest.h"
#include "motion/geometry.h"

namespace walkgen::testing {

// Parses .glb bytes; fails the test on any tinygltf error.
inline tinygltf::Model ParseGlb(const std::string& bytes) {
  tinygltf::TinyGLTF loader;
  tinygltf::Model model;
  std::string err, warn;
  const bool ok = loader.LoadBinaryFromMemory(&model, &err, &warn, reinterpret_cast<const unsigned char*>(bytes.data()),
                                              static_cast<unsigned int>(bytes.size()));
  EXPECT_TRUE(ok) << err;
  EXPECT_TRUE(warn.empty()) << warn;
  return model;
}

// The float values of an accessor, tightly packed (our writer never interleaves).
inline std::vector<float> AccessorFloats(const tinygltf::Model& m, int index) {
  const tinygltf::Accessor& a = m.accessors.at(index);
  const tinygltf::BufferView& v = m.bufferViews.at(a.bufferView);
  const int width = tinygltf::GetNumComponentsInType(a.type);
  std::vector<float> out(a.count * width);
  EXPECT_EQ(a.componentType, TINYGLTF_COMPONENT_TYPE_FLOAT);
  EXPECT_LE(v.byteOffset + a.byteOffset + out.size() * 4, m.buffers.at(v.buffer).data.size());
  std::memcpy(out.data(), m.buffers.at(v.buffer).data.data() + v.byteOffset + a.byteOffset, out.size() * 4);
  return out;
}

struct NodePose {
  std::vector<Vec3> local_t;
  std::vector<Quat> local_r;
};

// Local TRS of every node at keyframe `frame` of animation 0.
inline NodePose PoseAtKeyframe(const tinygltf::Model& m, int frame) {
  NodePose p;
  for (const tinygltf::Node& n : m.nodes) {
    p.local_t.push_back(n.translation.empty() ? Vec3{} : Vec3{n.translation[0], n.translation[1], n.translation[2]});
    p.local_r.push_back(n.rotation.empty() ? Quat{}
                                           : Quat{n.rotation[3], n.rotation[0], n.rotation[1], n.rotation[2]});
  }
  const tinygltf::Animation& anim = m.animations.at(0);
  for (const tinygltf::AnimationChannel& c : anim.channels) {
    const std::vector<float> v = AccessorFloats(m, anim.samplers.at(c.sampler).output);
    if (c.target_path == "translation") {
      p.local_t[c.target_node] = {v[frame * 3], v[frame * 3 + 1], v[frame * 3 + 2]};
    } else if (c.target_path == "rotation") {
      p.local_r[c.target_node] = {v[frame * 4 + 3], v[frame * 4], v[frame * 4 + 1], v[frame * 4 + 2]};
    }
  }
  return p;
}

// Global positions and rotations of every node (parents found from `children`).
inline void GlobalNodes(const tinygltf::Model& m, const NodePose& p, std::vector<Vec3>* pos, std::vector<Quat>* rot) {
  const int n = static_cast<int>(m.nodes.size());
  std::vector<int> parent(n, -1);
  for (int i = 0; i < n; ++i)
    for (int c : m.nodes[i].children) parent[c] = i;
  pos->assign(n, {});
  rot->assign(n, {});
  std::vector<bool> done(n, false);
  // Parents may follow children in node order in other writers; resolve recursively.
  std::function<void(int)> solve = [&](int i) {
    if (done[i]) return;
    if (parent[i] >= 0) {
      solve(parent[i]);
      (*rot)[i] = (*rot)[parent[i]] * p.local_r[i].Normalized();
      (*pos)[i] = (*pos)[parent[i]] + (*rot)[parent[i]].Rotate(p.local_t[i]);
    } else {
      (*rot)[i] = p.local_r[i].Normalized();
      (*pos)[i] = p.local_t[i];
    }
    done[i] = true;
  };
  for (int i = 0; i < n; ++i) solve(i);
}

inline int NodeNamed(const tinygltf::Model& m, const std::string& name) {
  for (size_t i = 0; i < m.nodes.size(); ++i)
    if (m.nodes[i].name == name) return static_cast<int>(i);
  return -1;
}

}  // namespace walkgen::testing
