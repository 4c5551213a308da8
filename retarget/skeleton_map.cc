#include "retarget/skeleton_map.h"

#include <algorithm>
#include <array>
#include <cctype>
#include <cmath>
#include <set>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "base/text.h"

namespace walkgen::retarget {
namespace {

bool IsIn(const std::string& s, std::initializer_list<const char*> words) {
  for (const char* w : words)
    if (s == w) return true;
  return false;
}

// Words a side letter may be glued to ("lfemur", "rhand", as in CMU's ASF-derived files).
bool StartsWithLimbWord(const std::string& s) {
  static const char* const kWords[] = {"thigh", "upleg",   "upperleg", "femur",   "leg",   "lowerleg", "shin",
                                       "calf",  "knee",    "tibia",    "foot",    "ankle", "toe",      "ball",
                                       "clav",  "shoulder", "collar",  "arm",     "upperarm", "uparm", "humerus",
                                       "forearm", "lowerarm", "elbow", "radius",  "ulna",  "hand",     "wrist",
                                       "hip",   "heel",    "finger",   "thumb",   "index", "middle",   "pinky"};
  for (const char* w : kWords)
    if (s.rfind(w, 0) == 0) return true;
  return false;
}

// Splits at separators, lower-to-upper case changes ("UpLeg"), the end of a capital run
// ("LHip" -> L, Hip) and letter/digit changes; lower case. Namespaces ("mixamorig:") and
// paths ("Armature|") are dropped first.
std::vector<std::string> Tokens(absl::string_view name) {
  const size_t cut = name.find_last_of(":|/\\");
  if (cut != absl::string_view::npos) name = name.substr(cut + 1);
  std::vector<std::string> out;
  std::string cur;
  const auto flush = [&] {
    if (!cur.empty()) out.push_back(cur);
    cur.clear();
  };
  for (size_t i = 0; i < name.size(); ++i) {
    const unsigned char c = static_cast<unsigned char>(name[i]);
    if (!std::isalnum(c)) {
      flush();
      continue;
    }
    if (!cur.empty()) {
      const unsigned char p = static_cast<unsigned char>(name[i - 1]);
      const bool next_lower = i + 1 < name.size() && std::islower(static_cast<unsigned char>(name[i + 1]));
      if ((std::islower(p) && std::isupper(c)) || (!!std::isdigit(p) != !!std::isdigit(c)) ||
          (std::isupper(p) && std::isupper(c) && next_lower))
        flush();
    }
    cur.push_back(static_cast<char>(std::tolower(c)));
  }
  flush();
  return out;
}

bool IsDigits(const std::string& s) {
  return !s.empty() && std::all_of(s.begin(), s.end(), [](unsigned char c) { return std::isdigit(c); });
}

}  // namespace

JointName ParseJointName(absl::string_view name) {
  std::vector<std::string> tokens = Tokens(name);
  // Rig prefixes: "Bip01 ", "mixamorig_", "DEF-", "CC_Base_", "joint_" ...
  size_t first = 0;
  while (first + 1 < tokens.size()) {
    const std::string& t = tokens[first];
    if (t == "bip" || t == "bip0") {
      ++first;
      while (first + 1 < tokens.size() && IsDigits(tokens[first])) ++first;
      continue;
    }
    if (IsIn(t, {"mixamorig", "def", "org", "mch", "cc", "base", "rig", "character", "char", "skeleton", "sk", "jnt",
                 "j", "bn", "bone", "b", "joint", "armature"})) {
      ++first;
      continue;
    }
    break;
  }
  JointName out;
  std::vector<std::string> rest;
  for (size_t i = first; i < tokens.size(); ++i) {
    std::string t = tokens[i];
    Side side = Side::kNone;
    if (t == "left" || t == "l") {
      side = Side::kLeft;
      t.clear();
    } else if (t == "right" || t == "r") {
      side = Side::kRight;
      t.clear();
    } else if (t.size() > 4 && t.rfind("left", 0) == 0) {
      side = Side::kLeft;
      t = t.substr(4);
    } else if (t.size() > 5 && t.rfind("right", 0) == 0) {
      side = Side::kRight;
      t = t.substr(5);
    } else if (t.size() > 1 && (t[0] == 'l' || t[0] == 'r') && StartsWithLimbWord(t.substr(1))) {
      side = t[0] == 'l' ? Side::kLeft : Side::kRight;
      t = t.substr(1);
    }
    if (side != Side::kNone) {
      // Two different side markers ("LeftArm_R") say nothing reliable.
      if (out.side != Side::kNone && out.side != side) return JointName{};
      out.side = side;
    }
    if (!t.empty() && !IsDigits(t)) rest.push_back(t);
  }
  for (const std::string& t : rest)
    if (IsIn(t, {"twist", "roll", "end", "nub", "site", "top", "tip", "ik", "fk", "pole", "target", "ctrl", "control",
                 "helper", "dummy", "null", "finger", "fingers", "thumb", "index", "middle", "ring", "pinky", "pinkie",
                 "little", "metacarpal", "carpal", "eye", "eyes", "jaw", "tongue", "teeth", "ear", "hair", "brow", "lid",
                 "cheek", "lip", "nose", "tail", "weapon", "prop", "breast", "heel", "offset", "bend"}))
      return JointName{out.side, Part::kExtra};
  const std::string key = absl::StrJoin(rest, "");
  const bool sided = out.side != Side::kNone;
  Part part = Part::kUnknown;
  if (!sided) {
    if (IsIn(key, {"hips", "hip", "pelvis"})) part = Part::kHips;
    else if (IsIn(key, {"spine", "chest", "upperchest", "lowerback", "upperback", "back", "torso", "abdomen", "thorax",
                        "waist", "belly", "spinelower", "spineupper", "spinemid"}))
      part = Part::kSpine;
    else if (IsIn(key, {"neck", "lowerneck", "upperneck"})) part = Part::kNeck;
    else if (key == "head") part = Part::kHead;
    else if (IsIn(key, {"root", "reference", "world", "master", "trajectory"})) part = Part::kRoot;
  } else {
    if (IsIn(key, {"shoulder", "clavicle", "collar", "collarbone", "clav", "scapula"})) part = Part::kShoulder;
    else if (IsIn(key, {"arm", "upperarm", "uparm", "humerus"})) part = Part::kUpperArm;
    else if (IsIn(key, {"forearm", "lowerarm", "loarm", "elbow", "radius", "ulna"})) part = Part::kLowerArm;
    else if (IsIn(key, {"hand", "wrist"})) part = Part::kHand;
    else if (IsIn(key, {"upleg", "upperleg", "thigh", "femur", "uleg"})) part = Part::kUpperLeg;
    else if (IsIn(key, {"leg", "lowerleg", "loleg", "shin", "calf", "knee", "tibia"})) part = Part::kLowerLeg;
    else if (IsIn(key, {"foot", "ankle"})) part = Part::kFoot;
    else if (IsIn(key, {"toe", "toes", "toebase", "ball"})) part = Part::kToes;
  }
  out.part = part;
  return out;
}

std::string DescribePart(Part part, Side side) {
  const char* s = side == Side::kLeft ? "left " : side == Side::kRight ? "right " : "";
  const char* p = "joint";
  switch (part) {
    case Part::kUnknown: p = "unknown joint"; break;
    case Part::kExtra: p = "extra joint"; break;
    case Part::kRoot: p = "root"; break;
    case Part::kHips: p = "hips"; break;
    case Part::kSpine: p = "spine"; break;
    case Part::kNeck: p = "neck"; break;
    case Part::kHead: p = "head"; break;
    case Part::kShoulder: p = "shoulder"; break;
    case Part::kUpperArm: p = "upper arm"; break;
    case Part::kLowerArm: p = "lower arm"; break;
    case Part::kHand: p = "hand"; break;
    case Part::kUpperLeg: p = "upper leg"; break;
    case Part::kLowerLeg: p = "lower leg"; break;
    case Part::kFoot: p = "foot"; break;
    case Part::kToes: p = "toes"; break;
  }
  return absl::StrCat(s, p);
}

absl::StatusOr<ModelJoints> FindModelJoints(const Skeleton& model) {
  ModelJoints m;
  std::vector<std::string> missing;
  const auto find = [&](const char* name, int* out) {
    *out = model.Find(name);
    if (*out < 0) missing.push_back(name);
  };
  find("joint_Root", &m.root);
  find("Hips", &m.hips);
  find("Spine", &m.spine);
  find("Chest", &m.chest);
  find("Neck", &m.neck);
  find("Head", &m.head);
  const char* const kSide[2] = {"_L", "_R"};
  for (int s = 0; s < 2; ++s) {
    find(absl::StrCat("Shoulder", kSide[s]).c_str(), &m.shoulder[s]);
    find(absl::StrCat("UpperArm", kSide[s]).c_str(), &m.upper_arm[s]);
    find(absl::StrCat("LowerArm", kSide[s]).c_str(), &m.lower_arm[s]);
    find(absl::StrCat("Hand", kSide[s]).c_str(), &m.hand[s]);
    find(absl::StrCat("UpperLeg", kSide[s]).c_str(), &m.upper_leg[s]);
    find(absl::StrCat("LowerLeg", kSide[s]).c_str(), &m.lower_leg[s]);
    find(absl::StrCat("Foot", kSide[s]).c_str(), &m.foot[s]);
    find(absl::StrCat("Toes", kSide[s]).c_str(), &m.toes[s]);
  }
  if (!missing.empty())
    return absl::FailedPreconditionError(
        absl::StrCat("the model skeleton lacks the dataset joints ", absl::StrJoin(missing, ", ")));
  return m;
}

int SkeletonMap::MappedCount() const {
  int n = 0;
  for (int s : source_of) n += s >= 0;
  return n;
}

std::vector<Vec3> RestPositions(const Skeleton& sk) {
  std::vector<Vec3> p(sk.joints.size());
  for (int j = 0; j < sk.NumJoints(); ++j) {
    const Joint& joint = sk.joints[j];
    p[j] = joint.parent < 0 ? joint.offset : p[joint.parent] + joint.offset;
  }
  return p;
}

namespace {

// The mapping's working state over one source skeleton.
class Mapper {
 public:
  explicit Mapper(const Skeleton& sk) : sk_(sk), rest_(RestPositions(sk)), children_(sk.joints.size()) {
    for (int j = 0; j < sk.NumJoints(); ++j) {
      names_.push_back(ParseJointName(sk.joints[j].name));
      if (sk.joints[j].parent >= 0) children_[sk.joints[j].parent].push_back(j);
    }
    double extent = 0;
    for (const Vec3& p : rest_) extent = std::max(extent, (p - rest_[0]).Norm());
    extent_ = extent;
  }

  absl::StatusOr<SkeletonMap> Run(const Skeleton& model);

 private:
  std::string Name(int j) const { return Quote(sk_.joints[j].name); }
  int Lca(int a, int b) const {
    std::set<int> up;
    for (int j = a; j >= 0; j = sk_.joints[j].parent) up.insert(j);
    for (int j = b; j >= 0; j = sk_.joints[j].parent)
      if (up.count(j)) return j;
    return -1;
  }
  bool Above(int ancestor, int j) const { return ancestor != j && sk_.IsAncestor(ancestor, j); }
  // The path from `from` (exclusive) down to `to` (inclusive); empty unless `from` is above.
  std::vector<int> PathDown(int from, int to) const {
    std::vector<int> path;
    if (!Above(from, to)) return path;
    for (int j = to; j != from; j = sk_.joints[j].parent) path.push_back(j);
    std::reverse(path.begin(), path.end());
    return path;
  }
  std::vector<int> Leaves(int under) const {
    std::vector<int> out;
    for (int j = 0; j < sk_.NumJoints(); ++j)
      if (children_[j].empty() && (under < 0 || Above(under, j))) out.push_back(j);
    return out;
  }
  double Up(int j) const { return rest_[j].Dot(up_); }

  // The joint named as `part` on `side`; -1 when none, an error entry when several on
  // different branches (several on one chain: the top one, e.g. Neck above Neck1).
  int Named(Part part, Side side) {
    std::vector<int> c;
    for (int j = 0; j < sk_.NumJoints(); ++j)
      if (names_[j].part == part && names_[j].side == side) c.push_back(j);
    if (c.empty()) return -1;
    for (size_t i = 1; i < c.size(); ++i)
      if (!sk_.IsAncestor(c[0], c[i])) {
        std::vector<std::string> q;
        for (int j : c) q.push_back(Name(j));
        errors_.push_back(absl::StrCat(DescribePart(part, side), " is ambiguous: ", absl::StrJoin(q, ", ")));
        return -1;
      }
    return c[0];
  }

  // Along a chain (top first), the start of the two consecutive non-extra bones with the
  // largest total length: femur + tibia in a leg, humerus + forearm in an arm, whatever the
  // twist bones, pelvis offsets or fingers around them. Returns {upper, lower, end} or
  // {-1,-1,-1} when the chain has fewer than three joints.
  std::array<int, 3> LongPair(const std::vector<int>& chain) const {
    std::vector<int> c;
    for (int j : chain)
      if (names_[j].part != Part::kExtra) c.push_back(j);
    std::array<int, 3> best = {-1, -1, -1};
    double best_len = -1;
    for (size_t i = 0; i + 2 < c.size(); ++i) {
      const double len = (rest_[c[i + 1]] - rest_[c[i]]).Norm() + (rest_[c[i + 2]] - rest_[c[i + 1]]).Norm();
      if (len > best_len * (1 + 1e-9)) {
        best_len = len;
        best = {c[i], c[i + 1], c[i + 2]};
      }
    }
    return best;
  }

  // The first non-extra joint below `j` on the way to `toward`, or -1.
  int NextToward(int j, int toward) const {
    for (int k : PathDown(j, toward))
      if (names_[k].part != Part::kExtra) return k;
    return -1;
  }
  // The deepest leaf under `j`, preferring non-extra leaves' parents' chains: the leaf of the
  // longest path (fingers of a hand, the end joint of a toe).
  int FarLeaf(int j, const Vec3& direction) const {
    int best = j;
    double best_d = -1e300;
    for (int leaf : Leaves(j)) {
      const double d = (rest_[leaf] - rest_[j]).Dot(direction);
      if (d > best_d) {
        best_d = d;
        best = leaf;
      }
    }
    return best;
  }

  void FindLegsByShape(int leg[2][4]);
  void FindArmsByShape(int hips, int arm[2][4]);
  Side SideByShape(int a, int b, bool* ok) const;
  // The side of the limb chain from `top` down to `end`: a side named anywhere on it wins
  // over the geometry (SideByShape of the two limbs' first joints `a` and `b`).
  Side ChainSide(int top, int end, int a, int b, bool* ok) const;

  const Skeleton& sk_;
  std::vector<Vec3> rest_;
  std::vector<std::vector<int>> children_;
  std::vector<JointName> names_;
  std::vector<std::string> errors_;
  double extent_ = 0;
  int leg_top_[2] = {-1, -1};  // the hips' children that hold each leg
  Vec3 up_{0, 1, 0};
  Vec3 forward_{0, 0, 1};
};

// Which of two limbs is the left one, from the rest pose: the character faces where its
// feet point (toes ahead of ankles), and left is up x forward.
Side Mapper::ChainSide(int top, int end, int a, int b, bool* ok) const {
  Side side = Side::kNone;
  for (int j : PathDown(top, end))
    if (names_[j].side != Side::kNone) side = names_[j].side;
  if (side == Side::kNone) return SideByShape(a, b, ok);
  *ok = true;
  return side;
}

Side Mapper::SideByShape(int a, int b, bool* ok) const {
  const Vec3 left = up_.Cross(forward_);
  const double d = (rest_[a] - rest_[b]).Dot(left);
  *ok = std::abs(d) > 1e-6 * std::max(extent_, 1e-12);
  return d > 0 ? Side::kLeft : Side::kRight;
}

void Mapper::FindLegsByShape(int leg[2][4]) {
  // The two leaves lowest in the rest pose whose paths part high above them: the feet.
  const std::vector<int> leaves = Leaves(-1);
  double best = 1e300;
  int fa = -1, fb = -1;
  for (size_t i = 0; i < leaves.size(); ++i)
    for (size_t k = i + 1; k < leaves.size(); ++k) {
      const int a = leaves[i], b = leaves[k];
      const int h = Lca(a, b);
      if (h < 0) continue;
      const double drop = Up(h) - std::max(Up(a), Up(b));
      if (drop < 0.25 * extent_) continue;  // toe and heel of one foot, two fingers
      const double score = Up(a) + Up(b);
      if (score < best) {
        best = score;
        fa = a;
        fb = b;
      }
    }
  if (fa < 0) return;
  const int hips = Lca(fa, fb);
  // Feet point forward: the toes' leaves lie ahead of the ankles in a standing rest pose.
  int ends[2] = {fa, fb};
  std::array<int, 3> parts[2];
  Vec3 fwd{0, 0, 0};
  for (int s = 0; s < 2; ++s) {
    parts[s] = LongPair(PathDown(hips, ends[s]));
    if (parts[s][2] >= 0) {
      Vec3 d = rest_[ends[s]] - rest_[parts[s][2]];
      d = d - up_ * d.Dot(up_);
      fwd = fwd + d;
    }
  }
  if (fwd.Norm() > 1e-9 * std::max(extent_, 1e-12)) forward_ = fwd * (1.0 / fwd.Norm());
  if (parts[0][0] < 0 || parts[1][0] < 0) return;
  bool ok = false;
  const Side side0 = ChainSide(hips, ends[0], parts[0][0], parts[1][0], &ok);
  if (!ok) return;
  for (int s = 0; s < 2; ++s) {
    const int index = (s == 0) == (side0 == Side::kLeft) ? 0 : 1;
    leg[index][0] = parts[s][0];
    leg[index][1] = parts[s][1];
    leg[index][2] = parts[s][2];
    leg[index][3] = NextToward(parts[s][2], ends[s]);
  }
}

void Mapper::FindArmsByShape(int hips, int arm[2][4]) {
  // The two leaves above the hips reaching furthest from the body's vertical line (T-pose
  // or A-pose alike), whose paths meet on the spine: the hands (or their finger tips).
  std::vector<int> candidates;
  for (int leaf : Leaves(hips)) {
    bool in_leg = false;
    for (int s = 0; s < 2; ++s) in_leg = in_leg || (leg_top_[s] >= 0 && sk_.IsAncestor(leg_top_[s], leaf));
    if (!in_leg) candidates.push_back(leaf);
  }
  const auto lateral = [&](int j) {
    Vec3 d = rest_[j] - rest_[hips];
    d = d - up_ * d.Dot(up_);
    return d.Norm();
  };
  double best = -1;
  int ha = -1, hb = -1;
  for (size_t i = 0; i < candidates.size(); ++i)
    for (size_t k = i + 1; k < candidates.size(); ++k) {
      const int a = candidates[i], b = candidates[k];
      const int c = Lca(a, b);
      if (c < 0 || c == a || c == b) continue;
      const double spread = (rest_[a] - rest_[b]).Norm();
      const double score = lateral(a) + lateral(b) + 1e-3 * spread;
      if (score > best * (1 + 1e-9)) {
        best = score;
        ha = a;
        hb = b;
      }
    }
  if (ha < 0) return;
  const int chest = Lca(ha, hb);
  int ends[2] = {ha, hb};
  std::array<int, 3> parts[2];
  for (int s = 0; s < 2; ++s) parts[s] = LongPair(PathDown(chest, ends[s]));
  if (parts[0][0] < 0 || parts[1][0] < 0) return;
  bool ok = false;
  const Side side0 = ChainSide(chest, ends[0], parts[0][0], parts[1][0], &ok);
  if (!ok) return;
  for (int s = 0; s < 2; ++s) {
    const int index = (s == 0) == (side0 == Side::kLeft) ? 0 : 1;
    const std::vector<int> above = PathDown(chest, parts[s][0]);
    arm[index][0] = above.size() >= 2 && names_[above[above.size() - 2]].part != Part::kExtra
                        ? above[above.size() - 2] : -1;  // the shoulder: the joint before the upper arm
    arm[index][1] = parts[s][0];
    arm[index][2] = parts[s][1];
    arm[index][3] = parts[s][2];
  }
}


absl::StatusOr<SkeletonMap> Mapper::Run(const Skeleton& model) {
  absl::StatusOr<ModelJoints> mj_or = FindModelJoints(model);
  if (!mj_or.ok()) return mj_or.status();
  const ModelJoints& mj = *mj_or;
  if (sk_.NumJoints() < 9)
    return absl::InvalidArgumentError(absl::StrCat("the skeleton has ", sk_.NumJoints(),
                                                   " joints; a humanoid needs at least 9 (hips, two legs of three, "
                                                   "and two arms of two on a chest)"));
  if (!(extent_ > 1e-9))
    return absl::InvalidArgumentError("every joint of the rest pose is at the same point; the skeleton has no shape");
  const Side kSides[2] = {Side::kLeft, Side::kRight};
  const char* const kSideName[2] = {"left", "right"};

  // Up: a BVH file is Y-up by convention; a figure flat in Y (a Z-up file) stands along Z.
  {
    double lo[3] = {1e300, 1e300, 1e300}, hi[3] = {-1e300, -1e300, -1e300};
    for (const Vec3& p : rest_) {
      const double v[3] = {p.x, p.y, p.z};
      for (int a = 0; a < 3; ++a) lo[a] = std::min(lo[a], v[a]), hi[a] = std::max(hi[a], v[a]);
    }
    if (hi[1] - lo[1] < 0.2 * extent_ && hi[2] - lo[2] > 0.5 * extent_) up_ = {0, 0, 1};
  }

  int leg[2][4];
  for (int s = 0; s < 2; ++s) {
    leg[s][0] = Named(Part::kUpperLeg, kSides[s]);
    leg[s][1] = Named(Part::kLowerLeg, kSides[s]);
    leg[s][2] = Named(Part::kFoot, kSides[s]);
    leg[s][3] = Named(Part::kToes, kSides[s]);
  }
  const bool legs_named = leg[0][0] >= 0 && leg[0][1] >= 0 && leg[0][2] >= 0 && leg[1][0] >= 0 && leg[1][1] >= 0 &&
                          leg[1][2] >= 0;
  if (!legs_named) {
    int shape[2][4] = {{-1, -1, -1, -1}, {-1, -1, -1, -1}};
    FindLegsByShape(shape);
    for (int s = 0; s < 2; ++s)
      for (int k = 0; k < 4; ++k)
        if (leg[s][k] < 0) leg[s][k] = shape[s][k];
  }
  for (int s = 0; s < 2; ++s) {
    const Part parts[3] = {Part::kUpperLeg, Part::kLowerLeg, Part::kFoot};
    std::vector<std::string> missing;
    for (int k = 0; k < 3; ++k)
      if (leg[s][k] < 0) missing.push_back(DescribePart(parts[k], Side::kNone));
    if (!missing.empty())
      errors_.push_back(absl::StrCat("no ", kSideName[s], " ", absl::StrJoin(missing, ", "),
                                     " (no joint is named like one, e.g. ",
                                     s == 0 ? "LeftUpLeg/LeftLeg/LeftFoot or Thigh_L/Calf_L/Foot_L"
                                            : "RightUpLeg/RightLeg/RightFoot or Thigh_R/Calf_R/Foot_R",
                                     ", and the rest pose shows no leg ending low)"));
    for (int k = 0; k + 1 < 4; ++k)
      if (leg[s][k] >= 0 && leg[s][k + 1] >= 0 && !Above(leg[s][k], leg[s][k + 1]))
        errors_.push_back(absl::StrCat(Name(leg[s][k + 1]), " (", kSideName[s], " ",
                                       DescribePart(k + 1 == 3 ? Part::kToes : parts[k + 1], Side::kNone),
                                       ") does not hang below ", Name(leg[s][k])));
  }
  if (!errors_.empty()) return absl::InvalidArgumentError(absl::StrJoin(errors_, "; "));

  const int hips = Lca(leg[0][0], leg[1][0]);
  if (hips < 0 || hips == leg[0][0] || hips == leg[1][0])
    return absl::InvalidArgumentError(absl::StrCat("the legs ", Name(leg[0][0]), " and ", Name(leg[1][0]),
                                                   " do not meet at a hips joint"));
  for (int s = 0; s < 2; ++s) {
    const std::vector<int> path = PathDown(hips, leg[s][0]);
    leg_top_[s] = path.empty() ? -1 : path[0];
  }
  // Up, now that the body is known: from between the feet to the hips.
  {
    const Vec3 feet = (rest_[leg[0][2]] + rest_[leg[1][2]]) * 0.5;
    const Vec3 d = rest_[hips] - feet;
    if (d.Norm() > 1e-6 * extent_) up_ = d * (1.0 / d.Norm());
    Vec3 fwd{0, 0, 0};
    for (int s = 0; s < 2; ++s) {
      const int tip = leg[s][3] >= 0 ? leg[s][3] : FarLeaf(leg[s][2], forward_);
      Vec3 f = rest_[tip] - rest_[leg[s][2]];
      fwd = fwd + (f - up_ * f.Dot(up_));
    }
    if (fwd.Norm() > 1e-6 * extent_) forward_ = fwd * (1.0 / fwd.Norm());
  }
  const auto in_leg = [&](int j) {
    return (leg_top_[0] >= 0 && sk_.IsAncestor(leg_top_[0], j)) || (leg_top_[1] >= 0 && sk_.IsAncestor(leg_top_[1], j));
  };

  int arm[2][4];  // shoulder, upper arm, lower arm, hand
  for (int s = 0; s < 2; ++s) {
    arm[s][0] = Named(Part::kShoulder, kSides[s]);
    arm[s][1] = Named(Part::kUpperArm, kSides[s]);
    arm[s][2] = Named(Part::kLowerArm, kSides[s]);
    arm[s][3] = Named(Part::kHand, kSides[s]);
  }
  if (arm[0][1] < 0 || arm[0][2] < 0 || arm[1][1] < 0 || arm[1][2] < 0) {
    int shape[2][4] = {{-1, -1, -1, -1}, {-1, -1, -1, -1}};
    FindArmsByShape(hips, shape);
    for (int s = 0; s < 2; ++s)
      for (int k = 0; k < 4; ++k)
        if (arm[s][k] < 0) arm[s][k] = shape[s][k];
  }
  for (int s = 0; s < 2; ++s) {
    const Part parts[4] = {Part::kShoulder, Part::kUpperArm, Part::kLowerArm, Part::kHand};
    std::vector<std::string> missing;
    for (int k = 1; k < 3; ++k)
      if (arm[s][k] < 0) missing.push_back(DescribePart(parts[k], Side::kNone));
    if (!missing.empty())
      errors_.push_back(absl::StrCat("no ", kSideName[s], " ", absl::StrJoin(missing, ", "),
                                     " (no joint is named like one, e.g. ",
                                     s == 0 ? "LeftArm/LeftForeArm or UpperArm_L/LowerArm_L"
                                            : "RightArm/RightForeArm or UpperArm_R/LowerArm_R",
                                     ", and the rest pose shows no arm reaching out from the spine)"));
    for (int k = 0; k < 4; ++k) {
      if (arm[s][k] < 0) continue;
      if (!Above(hips, arm[s][k]) || in_leg(arm[s][k]))
        errors_.push_back(absl::StrCat(Name(arm[s][k]), " (", DescribePart(parts[k], kSides[s]),
                                       ") is not on the upper body above the hips ", Name(hips)));
      for (int n = k + 1; n < 4; ++n)
        if (arm[s][n] >= 0 && !Above(arm[s][k], arm[s][n])) {
          errors_.push_back(absl::StrCat(Name(arm[s][n]), " (", DescribePart(parts[n], kSides[s]),
                                         ") is not below ", Name(arm[s][k])));
          break;
        }
    }
  }
  if (!errors_.empty()) return absl::InvalidArgumentError(absl::StrJoin(errors_, "; "));

  const int chest = Lca(arm[0][1], arm[1][1]);
  if (chest < 0 || !Above(hips, chest) || in_leg(chest) || chest == arm[0][1] || chest == arm[1][1])
    return absl::InvalidArgumentError(absl::StrCat("the arms ", Name(arm[0][1]), " and ", Name(arm[1][1]),
                                                   " do not meet on a spine above the hips ", Name(hips)));
  for (int s = 0; s < 2; ++s) {
    // The shoulder must lie between the chest and the arm; otherwise it is just an extra.
    if (arm[s][0] >= 0 && !Above(chest, arm[s][0])) arm[s][0] = -1;
    if (arm[s][0] < 0) {
      const std::vector<int> path = PathDown(chest, arm[s][1]);
      for (size_t i = 0; i + 1 < path.size(); ++i)
        if (names_[path[i]].part != Part::kExtra) arm[s][0] = path[i];
    }
    if (arm[s][3] < 0) arm[s][3] = NextToward(arm[s][2], FarLeaf(arm[s][2], rest_[arm[s][2]] - rest_[arm[s][1]]));
    if (leg[s][3] < 0) leg[s][3] = NextToward(leg[s][2], FarLeaf(leg[s][2], forward_));
  }
  const auto in_arm = [&](int j) {
    for (int s = 0; s < 2; ++s) {
      const int top = arm[s][0] >= 0 ? arm[s][0] : arm[s][1];
      if (sk_.IsAncestor(top, j)) return true;
    }
    return false;
  };
  int spine = -1;
  for (int j : PathDown(hips, chest))
    if (j != chest && names_[j].part != Part::kExtra) {
      spine = j;
      break;
    }
  // Neck and head: named, or the chain from the chest to its highest leaf outside the arms.
  int neck = Named(Part::kNeck, Side::kNone), head = Named(Part::kHead, Side::kNone);
  if (neck >= 0 && (!Above(chest, neck) || in_arm(neck))) neck = -1;
  if (head >= 0 && (!Above(chest, head) || in_arm(head))) head = -1;
  if (neck >= 0 && head >= 0 && !Above(neck, head)) neck = -1;
  int top_leaf = -1;
  for (int leaf : Leaves(chest))
    if (!in_arm(leaf) && (top_leaf < 0 || Up(leaf) > Up(top_leaf))) top_leaf = leaf;
  if (head < 0 && neck < 0 && top_leaf >= 0) {
    std::vector<int> chain;
    for (int j : PathDown(chest, top_leaf))
      if (names_[j].part != Part::kExtra) chain.push_back(j);
    if (chain.size() == 1) head = chain[0];
    if (chain.size() >= 2) neck = chain[0], head = chain[1];
  } else if (head >= 0 && neck < 0) {
    for (int j : PathDown(chest, head))
      if (j != head && names_[j].part != Part::kExtra) {
        neck = j;
        break;
      }
  } else if (head < 0 && neck >= 0 && top_leaf >= 0 && Above(neck, top_leaf)) {
    head = NextToward(neck, top_leaf);
  }
  if (!errors_.empty()) return absl::InvalidArgumentError(absl::StrJoin(errors_, "; "));

  SkeletonMap map;
  map.source_of.assign(model.joints.size(), -1);
  map.model_of.assign(sk_.joints.size(), -1);
  std::vector<std::string> clashes;
  const auto set = [&](int model_joint, int source_joint) {
    if (source_joint < 0) return;
    if (map.model_of[source_joint] >= 0) {
      clashes.push_back(absl::StrCat(Name(source_joint), " would play both ",
                                     model.joints[map.model_of[source_joint]].name, " and ",
                                     model.joints[model_joint].name));
      return;
    }
    map.source_of[model_joint] = source_joint;
    map.model_of[source_joint] = model_joint;
  };
  set(mj.hips, hips);
  set(mj.spine, spine);
  set(mj.chest, chest);
  set(mj.neck, neck);
  set(mj.head, head);
  for (int s = 0; s < 2; ++s) {
    set(mj.upper_leg[s], leg[s][0]);
    set(mj.lower_leg[s], leg[s][1]);
    set(mj.foot[s], leg[s][2]);
    set(mj.toes[s], leg[s][3]);
    set(mj.shoulder[s], arm[s][0]);
    set(mj.upper_arm[s], arm[s][1]);
    set(mj.lower_arm[s], arm[s][2]);
    set(mj.hand[s], arm[s][3]);
  }
  if (!clashes.empty()) return absl::InvalidArgumentError(absl::StrJoin(clashes, "; "));
  return map;
}

}  // namespace

absl::StatusOr<SkeletonMap> MapSkeleton(const Skeleton& source, const Skeleton& model) {
  return Mapper(source).Run(model);
}

}  // namespace walkgen::retarget
