#include "src/core/torch_archive.h"

#include <fmt/format.h>

#include <algorithm>
#include <cctype>
#include <cstring>
#include <map>
#include <memory>
#include <set>
#include <utility>

#include <zlib.h>

#include "src/core/check.h"
#include "src/core/fnv.h"

namespace dnd {
namespace {

constexpr char kChecksumTag[] = "dnd-fnv1a64:";
constexpr size_t kEndRecordBytes = 22;  // end of central directory, without its comment

uint64_t little_endian(const char* at, int width) {
  uint64_t v = 0;
  for (int i = width - 1; i >= 0; --i) v = (v << 8) | static_cast<unsigned char>(at[i]);
  return v;
}

// The offset of the end-of-central-directory record whose comment runs exactly to the end of the file;
// npos when there is none (a truncated or foreign file).
size_t find_end_record(const std::vector<char>& bytes) {
  if (bytes.size() < kEndRecordBytes) return std::string::npos;
  const size_t lowest = bytes.size() >= kEndRecordBytes + 65535 ? bytes.size() - kEndRecordBytes - 65535 : 0;
  for (size_t at = bytes.size() - kEndRecordBytes + 1; at-- > lowest;) {
    if (std::memcmp(bytes.data() + at, "PK\5\6", 4) == 0 &&
        at + kEndRecordBytes + little_endian(bytes.data() + at + 20, 2) == bytes.size()) {
      return at;
    }
  }
  return std::string::npos;
}

std::string hex(uint64_t v) { return fmt::format("{:016x}", v); }

// ---- the zip archive ----

struct Record {
  uint64_t data_at = 0, size = 0;
};

class ArchiveReader {
 public:
  ArchiveReader(const std::vector<char>& bytes, const std::string& path, const char* what)
      : bytes_(bytes), prefix_(str_cat(what, " '", path, "'")) {}

  // The records by name; throws where the directory or a record does not fit in the file.
  std::map<std::string, Record> records(size_t end) const {
    const char* e = bytes_.data() + end;
    uint64_t entries = little_endian(e + 10, 2), directory_size = little_endian(e + 12, 4),
             directory_at = little_endian(e + 16, 4);
    uint64_t directory_limit = end;
    if (entries == 0xffff || directory_size == 0xffffffffu || directory_at == 0xffffffffu) {  // zip64
      require(end >= 20 && std::memcmp(e - 20, "PK\6\7", 4) == 0, "its zip64 locator is missing");
      const uint64_t record_at = little_endian(e - 12, 8);
      require(record_at + 56 <= end - 20 && std::memcmp(bytes_.data() + record_at, "PK\6\6", 4) == 0,
              "its zip64 end record lies outside the file");
      const char* r = bytes_.data() + record_at;
      entries = little_endian(r + 32, 8);
      directory_size = little_endian(r + 40, 8);
      directory_at = little_endian(r + 48, 8);
      directory_limit = record_at;
    }
    require(directory_at <= directory_limit && directory_size <= directory_limit - directory_at,
            "its zip directory points outside the file");
    require(entries <= directory_size / 46, "its zip directory lists more entries than it can hold");
    std::map<std::string, Record> out;
    uint64_t at = directory_at;
    const uint64_t directory_end = directory_at + directory_size;
    for (uint64_t i = 0; i < entries; ++i) {
      require(at + 46 <= directory_end && std::memcmp(bytes_.data() + at, "PK\1\2", 4) == 0,
              fmt::format("zip directory entry {} is damaged", i));
      const char* c = bytes_.data() + at;
      const uint64_t method = little_endian(c + 10, 2), name_size = little_endian(c + 28, 2),
                     extra_size = little_endian(c + 30, 2), comment_size = little_endian(c + 32, 2);
      uint64_t compressed = little_endian(c + 20, 4), size = little_endian(c + 24, 4),
               local_at = little_endian(c + 42, 4);
      require(at + 46 + name_size + extra_size + comment_size <= directory_end,
              fmt::format("zip directory entry {} runs past the directory", i));
      const std::string name(c + 46, name_size);
      read_zip64_extra(c + 46 + name_size, extra_size, &size, &compressed, &local_at, name);
      require(method == 0 && compressed == size,
              fmt::format("record '{}' is compressed (method {}); torch.save and dnd store records as they are",
                          name, method));
      require(local_at + 30 <= directory_at && std::memcmp(bytes_.data() + local_at, "PK\3\4", 4) == 0,
              fmt::format("record '{}' has no local header where the directory says", name));
      const char* l = bytes_.data() + local_at;
      const uint64_t data_at = local_at + 30 + little_endian(l + 26, 2) + little_endian(l + 28, 2);
      require(data_at <= directory_at && size <= directory_at - data_at,
              fmt::format("record '{}' runs past the end of the data", name));
      require(out.emplace(name, Record{data_at, size}).second, fmt::format("record '{}' is listed twice", name));
      at += 46 + name_size + extra_size + comment_size;
    }
    return out;
  }

  [[noreturn]] void fail(const std::string& why) const {
    throw Error(str_cat(prefix_, " is truncated or corrupt: ", why, "; use an earlier copy or save it again"));
  }
  void require(bool ok, const std::string& why) const {
    if (!ok) fail(why);
  }

 private:
  // A zip64 extra field (id 1) holds, in this order, the sizes and offset whose 32-bit fields are all ones.
  void read_zip64_extra(const char* extra, uint64_t extra_size, uint64_t* size, uint64_t* compressed,
                        uint64_t* local_at, const std::string& name) const {
    for (uint64_t at = 0; at + 4 <= extra_size;) {
      const uint64_t id = little_endian(extra + at, 2), field_size = little_endian(extra + at + 2, 2);
      require(at + 4 + field_size <= extra_size, fmt::format("record '{}' has a damaged extra field", name));
      if (id == 1) {
        uint64_t used = 0;
        for (uint64_t* v : {size, compressed, local_at}) {
          if (*v != 0xffffffffu) continue;
          require(used + 8 <= field_size, fmt::format("record '{}' has a short zip64 field", name));
          *v = little_endian(extra + at + 4 + used, 8);
          used += 8;
        }
      }
      at += 4 + field_size;
    }
  }

  const std::vector<char>& bytes_;
  std::string prefix_;
};

// ---- the pickle ----

enum class Kind { kMark, kNone, kBool, kInt, kFloat, kString, kTuple, kList, kDict, kGlobal, kStorage, kTensor };

constexpr int kMaxHeight = 64;                    // nesting of containers and tuples
constexpr size_t kMaxStack = size_t{1} << 22;     // values on the stack at once
constexpr int64_t kMaxDimensions = 32;
constexpr int64_t kMaxExtent = int64_t{1} << 48;  // elements one size or stride may span

constexpr size_t kUnset = SIZE_MAX;

struct Value {
  Kind kind = Kind::kNone;
  int64_t number = 0;                          // kInt; kStorage: element count
  std::shared_ptr<const std::string> text{};   // kString; kGlobal: "module.name"; kStorage: its key
  std::shared_ptr<const std::vector<Value>> items{};  // kTuple
  int height = 0;         // nesting below this value
  bool container = false;  // a dict or list, or a tuple holding one: used once (see get)
  size_t start = kUnset;   // offset of the first opcode that builds this value
  size_t op_length = 0;    // kGlobal: bytes of the one opcode that pushed it (GLOBAL, BINGET, LONG_BINGET)
  // kDict: made by collections.OrderedDict(); its entries and whether BUILD gave it its _metadata.
  bool ordered = false, built = false;
  int64_t entries = 0;
  std::shared_ptr<const std::string> first_key{};
  Kind first_value = Kind::kNone;
  bool has_metadata_key = false;
};

// One change to data.pkl: `length` bytes at `at` replaced by `text`.
struct Edit {
  size_t at, length;
  std::string text;
};

const char* kind_name(Kind k) {
  switch (k) {
    case Kind::kMark: return "a mark";
    case Kind::kNone: return "None";
    case Kind::kBool: return "a bool";
    case Kind::kInt: return "an int";
    case Kind::kFloat: return "a float";
    case Kind::kString: return "a string";
    case Kind::kTuple: return "a tuple";
    case Kind::kList: return "a list";
    case Kind::kDict: return "a dict";
    case Kind::kGlobal: return "a global";
    case Kind::kStorage: return "a storage";
    case Kind::kTensor: return "a tensor";
  }
  return "?";
}

// Bytes per element of the storage globals torch.save writes.
const std::map<std::string, int64_t>& storage_types() {
  static const std::map<std::string, int64_t> types = {
      {"torch.FloatStorage", 4},  {"torch.DoubleStorage", 8},       {"torch.HalfStorage", 2},
      {"torch.BFloat16Storage", 2}, {"torch.LongStorage", 8},       {"torch.IntStorage", 4},
      {"torch.ShortStorage", 2},  {"torch.CharStorage", 1},         {"torch.ByteStorage", 1},
      {"torch.BoolStorage", 1},   {"torch.ComplexFloatStorage", 8}, {"torch.ComplexDoubleStorage", 16}};
  return types;
}

const std::set<std::string>& callables() {
  static const std::set<std::string> names = {"torch._utils._rebuild_tensor_v2", "torch._utils._rebuild_parameter",
                                              "collections.OrderedDict", "torch.jit._pickle.restore_type_tag"};
  return names;
}

// A TorchScript type tag as LibTorch writes it ("Dict[str, Tensor]"): names, brackets, commas, spaces.
bool plausible_type_tag(const std::string& tag) {
  if (tag.empty() || tag.size() > 256) return false;
  int depth = 0;
  for (char c : tag) {
    if (c == '[') ++depth;
    if (c == ']' && --depth < 0) return false;
    if (!(std::isalnum(static_cast<unsigned char>(c)) || c == '[' || c == ']' || c == ',' || c == ' ' || c == '_' ||
          c == '.'))
      return false;
  }
  return depth == 0;
}

bool plausible_location(const std::string& location) {
  if (location == "cpu" || location == "cuda") return true;
  if (location.rfind("cuda:", 0) != 0 || location.size() == 5 || location.size() > 8) return false;
  return std::all_of(location.begin() + 5, location.end(), [](char c) { return c >= '0' && c <= '9'; });
}

class PickleChecker {
 public:
  PickleChecker(const char* data, size_t size, const std::function<int64_t(const std::string&)>& storage_bytes,
                const std::string& source)
      : data_(data), size_(size), storage_bytes_(storage_bytes), source_(source) {}

  void run() {
    while (true) {
      op_at_ = at_;
      const auto op = static_cast<unsigned char>(take(1)[0]);
      if (op == '.') break;  // STOP
      step(op);
    }
    require(stack_.size() == 1 && stack_[0].kind != Kind::kMark && marks_.empty(),
            fmt::format("STOP with {} values on the stack; a pickle ends with exactly one", stack_.size()));
    require(stack_[0].kind != Kind::kGlobal && stack_[0].kind != Kind::kStorage,
            fmt::format("the pickle's value is {}, not data", kind_name(stack_[0].kind)));
    require(at_ == size_, fmt::format("{} bytes follow STOP", size_ - at_));
    if (stack_[0].ordered) rewrite_needed_ = true;
  }

  // data.pkl as LibTorch can read it, or "" where it can as it is. LibTorch turns every OrderedDict() into
  // None (right for a tensor's backward hooks, wrong for a state dict), and has no BUILD, SETITEM or APPEND;
  // Python's torch.save of model.state_dict() has all of them. So, where an OrderedDict holds data or one of
  // those opcodes occurs: each OrderedDict() call becomes an empty dict (the callable's opcode "}", its empty
  // tuple and REDUCE dropped; memo entries stay where they were), SETITEM and APPEND become MARK ... SETITEMS
  // and MARK ... APPENDS, and each BUILD of {'_metadata': M} becomes the entry '_metadata': {'_metadata': M}
  // of its dict (MARK and the key before the state, SETITEMS for BUILD), which the reader drops again.
  std::string rewritten() const {
    if (!rewrite_needed_) return "";
    auto edits = edits_;
    std::stable_sort(edits.begin(), edits.end(), [](const Edit& a, const Edit& b) {
      return std::make_pair(a.at, a.length) < std::make_pair(b.at, b.length);
    });
    std::string out;
    out.reserve(size_ + 16 * edits.size());
    size_t at = 0;
    for (const auto& e : edits) {
      DND_CHECK(e.at >= at && e.at + e.length <= size_, source_, ": internal: overlapping pickle edits at byte ",
                e.at);
      out.append(data_ + at, e.at - at);
      out += e.text;
      at = e.at + e.length;
    }
    out.append(data_ + at, size_ - at);
    return out;
  }

 private:
  void step(unsigned char op) {
    switch (op) {
      case 0x80: {  // PROTO
        const auto version = static_cast<unsigned char>(take(1)[0]);
        require(version == 2, fmt::format("pickle protocol {}; save with torch.save's default (protocol 2)", version));
        break;
      }
      case '(': marks_.push_back(stack_.size()); push({Kind::kMark}); break;
      case '}': push(container(Kind::kDict)); break;
      case ']': push(container(Kind::kList)); break;
      case ')': push(tuple({})); break;
      case 't': {
        size_t start = 0;
        auto items = pop_to_mark(&start);
        Value v = tuple(std::move(items));
        v.start = start;
        push(std::move(v));
        break;
      }
      case 0x85: case 0x86: case 0x87: {  // TUPLE1..3
        std::vector<Value> items(op - 0x84);
        for (size_t i = items.size(); i-- > 0;) items[i] = pop();
        const size_t start = items.front().start;
        Value v = tuple(std::move(items));
        v.start = start;
        push(std::move(v));
        break;
      }
      case 's': {  // SETITEM
        Value value = pop(), key = pop();
        edits_.push_back({key.start, 0, "("});  // LibTorch has SETITEMS only
        edits_.push_back({op_at_, 1, "u"});
        rewrite_needed_ = true;
        store(top(Kind::kDict, "SETITEM"), {std::move(key), std::move(value)});
        break;
      }
      case 'u': {  // SETITEMS
        auto items = pop_to_mark();
        require(items.size() % 2 == 0, "SETITEMS with an odd number of values");
        store(top(Kind::kDict, "SETITEMS"), items);
        break;
      }
      case 'a': {  // APPEND
        Value value = pop();
        edits_.push_back({value.start, 0, "("});  // LibTorch has APPENDS only
        edits_.push_back({op_at_, 1, "e"});
        rewrite_needed_ = true;
        store(top(Kind::kList, "APPEND"), {std::move(value)});
        break;
      }
      case 'e': {  // APPENDS
        auto items = pop_to_mark();
        store(top(Kind::kList, "APPENDS"), items);
        break;
      }
      case 'X': push(string(static_cast<size_t>(little_endian(take(4), 4)))); break;  // BINUNICODE
      case 'q': put(little_endian(take(1), 1)); break;                                 // BINPUT
      case 'r': put(little_endian(take(4), 4)); break;                                 // LONG_BINPUT
      case 'h': get(little_endian(take(1), 1)); break;                                 // BINGET
      case 'j': get(little_endian(take(4), 4)); break;                                 // LONG_BINGET
      case 'J': push(integer(static_cast<int32_t>(little_endian(take(4), 4)))); break;   // BININT
      case 'K': push(integer(static_cast<int64_t>(little_endian(take(1), 1)))); break;   // BININT1
      case 'M': push(integer(static_cast<int64_t>(little_endian(take(2), 2)))); break;   // BININT2
      case 0x8a: {  // LONG1
        const auto n = static_cast<unsigned char>(take(1)[0]);
        require(n <= 8, fmt::format("an integer of {} bytes; at most 8 fit a checkpoint's fields", n));
        const char* b = take(n);
        uint64_t v = n ? little_endian(b, n) : 0;
        if (n > 0 && n < 8 && (static_cast<unsigned char>(b[n - 1]) & 0x80)) v |= ~uint64_t{0} << (8 * n);
        push(integer(static_cast<int64_t>(v)));
        break;
      }
      case 'G': take(8); push({Kind::kFloat}); break;  // BINFLOAT
      case 'N': push({Kind::kNone}); break;
      case 0x88: case 0x89: push({Kind::kBool}); break;  // NEWTRUE, NEWFALSE
      case 'c': global(); break;
      case 'R': reduce(); break;
      case 'Q': persistent_id(); break;  // BINPERSID
      case 'b': build(); break;
      default:
        fail(fmt::format("opcode 0x{:02x}, which no checkpoint or state dict uses", op));
    }
  }

  // ---- values ----
  Value container(Kind kind) const {
    Value v{kind};
    v.container = true;
    return v;
  }
  Value tuple(std::vector<Value> items) const {
    Value v{Kind::kTuple};
    for (const auto& item : items) {
      if (item.kind == Kind::kGlobal && !storage_types().count(*item.text))
        fail(fmt::format("the callable '{}' inside a tuple; checkpoints only call it", *item.text));
      v.height = std::max(v.height, item.height + 1);
      v.container = v.container || item.container;
    }
    require(v.height <= kMaxHeight, fmt::format("values nested more than {} deep", kMaxHeight));
    v.items = std::make_shared<const std::vector<Value>>(std::move(items));
    return v;
  }
  Value integer(int64_t n) const {
    Value v{Kind::kInt};
    v.number = n;
    return v;
  }
  Value string(size_t length) {
    Value v{Kind::kString};
    const char* s = take(length);
    v.text = std::make_shared<const std::string>(s, length);
    return v;
  }

  // ---- the stack and the memo ----
  void push(Value v) {
    require(stack_.size() < kMaxStack, fmt::format("more than {} values on the stack", kMaxStack));
    if (v.start == kUnset) v.start = op_at_;
    stack_.push_back(std::move(v));
  }
  Value pop() {
    require(!stack_.empty() && stack_.back().kind != Kind::kMark, "an opcode takes a value from an empty stack");
    Value v = std::move(stack_.back());
    stack_.pop_back();
    return v;
  }
  std::vector<Value> pop_to_mark(size_t* mark_start = nullptr) {
    require(!marks_.empty(), "an opcode needs a MARK and there is none");
    const size_t mark = marks_.back();
    marks_.pop_back();
    if (mark_start) *mark_start = stack_[mark].start;
    std::vector<Value> items(std::make_move_iterator(stack_.begin() + static_cast<std::ptrdiff_t>(mark) + 1),
                             std::make_move_iterator(stack_.end()));
    stack_.resize(mark);
    return items;
  }
  Value& top(Kind kind, const char* op) {
    require(!stack_.empty() && stack_.back().kind == kind,
            fmt::format("{} needs {} below its values, found {}", op, kind_name(kind),
                        stack_.empty() ? "nothing" : kind_name(stack_.back().kind)));
    return stack_.back();
  }
  // Puts `items` (keys and values of a dict, or elements of a list) into `target`.
  void store(Value& target, const std::vector<Value>& items) {
    if (target.ordered && !items.empty()) rewrite_needed_ = true;
    for (size_t i = 0; i < items.size(); ++i) {
      const Value& item = items[i];
      require(item.kind != Kind::kMark, "a MARK inside a dict's or list's values");
      require(item.kind != Kind::kGlobal && item.kind != Kind::kStorage,
              fmt::format("{} as a dict's or list's value; checkpoints hold data", kind_name(item.kind)));
      if (item.ordered) rewrite_needed_ = true;
      if (target.kind == Kind::kDict && i % 2 == 0) {
        require(item.kind == Kind::kString || item.kind == Kind::kInt,
                fmt::format("a dict key is {}; checkpoints have string keys", kind_name(item.kind)));
        if (target.entries++ == 0) {
          target.first_key = item.text;
          target.first_value = items[i + 1].kind;
        }
        if (item.kind == Kind::kString && *item.text == "_metadata") target.has_metadata_key = true;
      }
      target.height = std::max(target.height, item.height + 1);
    }
    require(target.height <= kMaxHeight, fmt::format("values nested more than {} deep", kMaxHeight));
  }
  void put(uint64_t index) {
    require(!stack_.empty() && stack_.back().kind != Kind::kMark, "BINPUT with nothing to remember");
    require(index <= memo_.size(), fmt::format("memo index {} skips entries (the memo holds {})", index, memo_.size()));
    if (index == memo_.size()) memo_.emplace_back();
    memo_[index] = stack_.back();
  }
  void get(uint64_t index) {
    require(index < memo_.size(), fmt::format("BINGET of memo entry {}, which was never stored", index));
    // A dict or list read twice would be shared or contain itself; torch.save never writes that.
    require(!memo_[index].container, fmt::format("memo entry {} (a dict or list) is read twice", index));
    Value v = memo_[index];
    v.start = op_at_;
    v.op_length = at_ - op_at_;
    push(std::move(v));
  }

  // ---- globals and calls ----
  void global() {
    const std::string module = line(), name = line();
    const std::string full = module + "." + name;
    require(callables().count(full) || storage_types().count(full),
            fmt::format("global '{}', which no checkpoint or state dict uses", full));
    Value v{Kind::kGlobal};
    v.text = std::make_shared<const std::string>(full);
    v.op_length = at_ - op_at_;
    push(std::move(v));
  }
  std::string line() {
    const size_t start = at_;
    while (at_ < size_ && data_[at_] != '\n' && at_ - start < 256) ++at_;
    require(at_ < size_ && data_[at_] == '\n', "a GLOBAL's name is cut off or longer than 256 bytes");
    return std::string(data_ + start, data_ + at_++);
  }

  void reduce() {
    const Value args = pop(), callable = pop();
    require(callable.kind == Kind::kGlobal && callables().count(*callable.text),
            fmt::format("REDUCE calls {}, not a function a checkpoint uses", kind_name(callable.kind)));
    require(args.kind == Kind::kTuple, fmt::format("REDUCE's arguments are {}, not a tuple", kind_name(args.kind)));
    const auto& a = *args.items;
    const std::string& name = *callable.text;
    if (name == "collections.OrderedDict") {
      require(a.empty(), "OrderedDict() is called with arguments");
      require(args.start + 1 == op_at_ && data_[args.start] == ')',
              "OrderedDict is not called as torch.save calls it (the callable, an empty tuple, REDUCE)");
      edits_.push_back({callable.start, callable.op_length, "}"});
      edits_.push_back({args.start, 2, ""});
      Value v = container(Kind::kDict);
      v.ordered = true;
      v.start = callable.start;
      push(std::move(v));
    } else if (name == "torch.jit._pickle.restore_type_tag") {
      require(a.size() == 2 && (a[0].kind == Kind::kDict || a[0].kind == Kind::kList) &&
                  a[1].kind == Kind::kString && plausible_type_tag(*a[1].text),
              "restore_type_tag takes a dict or list and a type name");
      Value v = a[0];
      v.start = callable.start;
      push(std::move(v));
    } else if (name == "torch._utils._rebuild_parameter") {
      require(a.size() == 3 && a[0].kind == Kind::kTensor && a[1].kind == Kind::kBool && a[2].kind == Kind::kDict,
              "_rebuild_parameter takes (tensor, requires_grad, hooks)");
      Value v = a[0];
      v.start = callable.start;
      push(std::move(v));
    } else {
      rebuild_tensor(a);
      stack_.back().start = callable.start;
    }
  }

  // BUILD: only the state torch.save gives a state dict, {'_metadata': {module: {'version': n}}}, once.
  void build() {
    const Value state = pop();
    require(!stack_.empty() && stack_.back().kind == Kind::kDict && stack_.back().ordered,
            "BUILD of something other than an OrderedDict; a checkpoint or state dict has no other objects");
    Value& target = stack_.back();
    require(state.kind == Kind::kDict && state.entries == 1 && state.first_key && *state.first_key == "_metadata" &&
                state.first_value == Kind::kDict,
            "BUILD's state is not {'_metadata': {...}}, the only state a state dict's OrderedDict has");
    require(!target.built, "a second BUILD of one OrderedDict");
    require(!target.has_metadata_key, "an OrderedDict with an entry '_metadata' of its own and a BUILD");
    target.built = target.has_metadata_key = true;
    static const std::string kMarkAndMetadataKey = std::string("(X\x09\0\0\0_metadata", 15);
    edits_.push_back({state.start, 0, kMarkAndMetadataKey});
    edits_.push_back({op_at_, 1, "u"});
    rewrite_needed_ = true;
  }

  // _rebuild_tensor_v2(storage, offset, size, stride, requires_grad, backward_hooks[, metadata])
  void rebuild_tensor(const std::vector<Value>& a) {
    require((a.size() == 6 || a.size() == 7) && a[0].kind == Kind::kStorage && a[1].kind == Kind::kInt &&
                a[2].kind == Kind::kTuple && a[3].kind == Kind::kTuple && a[4].kind == Kind::kBool &&
                a[5].kind == Kind::kDict && (a.size() == 6 || a[6].kind == Kind::kDict),
            "_rebuild_tensor_v2 takes (storage, offset, sizes, strides, requires_grad, hooks)");
    const auto& sizes = *a[2].items;
    const auto& strides = *a[3].items;
    require(sizes.size() == strides.size() && static_cast<int64_t>(sizes.size()) <= kMaxDimensions,
            fmt::format("a tensor with {} sizes and {} strides (at most {} dimensions)", sizes.size(),
                        strides.size(), kMaxDimensions));
    const int64_t offset = a[1].number;
    require(offset >= 0 && offset <= a[0].number, fmt::format("a tensor starts at element {} of a storage of {}",
                                                              offset, a[0].number));
    bool empty = false;
    int64_t last = offset;  // the highest element the tensor reads
    for (size_t d = 0; d < sizes.size(); ++d) {
      require(sizes[d].kind == Kind::kInt && strides[d].kind == Kind::kInt, "a tensor size or stride is not an int");
      const int64_t n = sizes[d].number, s = strides[d].number;
      require(n >= 0 && n <= kMaxExtent && s >= 0 && s <= kMaxExtent,
              fmt::format("tensor size {} / stride {} out of range", n, s));
      if (n == 0) empty = true;
      else if (!empty) {
        require(static_cast<unsigned __int128>(n - 1) * static_cast<unsigned __int128>(s) <=
                    static_cast<unsigned __int128>(kMaxExtent),
                "a tensor spans more elements than any storage holds");
        last += (n - 1) * s;
        require(last <= kMaxExtent, "a tensor spans more elements than any storage holds");
      }
    }
    require(empty || last < a[0].number,
            fmt::format("a tensor reads element {} of a storage of {} elements", last, a[0].number));
    push({Kind::kTensor});
  }

  // ("storage", torch.<Type>Storage, key, location, numel): a record data/KEY holding numel elements.
  void persistent_id() {
    const Value id = pop();
    require(id.kind == Kind::kTuple && id.items->size() == 5, "a persistent id that is not a 5-tuple");
    const auto& p = *id.items;
    require(p[0].kind == Kind::kString && *p[0].text == "storage" && p[1].kind == Kind::kGlobal &&
                storage_types().count(*p[1].text) && p[2].kind == Kind::kString && p[3].kind == Kind::kString &&
                p[4].kind == Kind::kInt,
            "a persistent id that is not (\"storage\", torch.<Type>Storage, key, location, numel)");
    const std::string& key = *p[2].text;
    require(!key.empty() && key.size() <= 64 && std::all_of(key.begin(), key.end(), [](char c) {
              return std::isalnum(static_cast<unsigned char>(c)) || c == '_';
            }),
            "a storage key that is not a record name");
    require(plausible_location(*p[3].text), fmt::format("storage location '{}' (cpu or cuda:N)", *p[3].text));
    const int64_t element_bytes = storage_types().at(*p[1].text);
    const int64_t numel = p[4].number;
    const int64_t record = storage_bytes_(key);
    require(record >= 0, fmt::format("storage '{}' has no record data/{} in the archive", key, key));
    require(numel >= 0 && numel <= record / element_bytes,
            fmt::format("storage '{}' claims {} elements of {} bytes; its record has {} bytes", key, numel,
                        element_bytes, record));
    const auto seen = storages_.emplace(key, std::make_pair(*p[1].text, numel));
    require(seen.first->second == std::make_pair(*p[1].text, numel),
            fmt::format("storage '{}' is read as two different types or sizes", key));
    Value v{Kind::kStorage};
    v.number = numel;
    v.text = p[2].text;
    v.start = id.start;
    push(std::move(v));
  }

  // ---- reading ----
  const char* take(size_t n) {
    require(n <= size_ - at_, "the pickle ends inside an opcode (truncated)");
    const char* p = data_ + at_;
    at_ += n;
    return p;
  }
  [[noreturn]] void fail(const std::string& why) const {
    throw Error(fmt::format("{}: unsafe or corrupt pickle at byte {} of data.pkl: {}", source_, op_at_, why));
  }
  void require(bool ok, const std::string& why) const {
    if (!ok) fail(why);
  }

  const char* data_;
  size_t size_;
  const std::function<int64_t(const std::string&)>& storage_bytes_;
  std::string source_;
  size_t at_ = 0, op_at_ = 0;
  std::vector<Value> stack_;
  std::vector<size_t> marks_;
  std::vector<Value> memo_;
  std::vector<Edit> edits_;
  bool rewrite_needed_ = false;
  std::map<std::string, std::pair<std::string, int64_t>> storages_;
};

// ---- writing an archive ----

void put_little_endian(std::vector<char>& out, uint64_t v, int width) {
  for (int i = 0; i < width; ++i) out.push_back(static_cast<char>((v >> (8 * i)) & 0xff));
}

// `bytes`' archive again, with `pickle` in place of the record `replaced`: every record stored, under its name,
// with its CRC-32, in a plain (not zip64) archive.
std::vector<char> archive_with_pickle(const std::vector<char>& bytes, const std::map<std::string, Record>& records,
                                      const Record* replaced, const std::string& pickle, const std::string& path,
                                      const char* what) {
  struct Entry {
    const std::string* name;
    uint64_t crc, size, local_at;
  };
  std::vector<Entry> entries;
  std::vector<char> out;
  out.reserve(bytes.size() + pickle.size());
  for (const auto& [name, record] : records) {
    const char* data = &record == replaced ? pickle.data() : bytes.data() + record.data_at;
    const uint64_t size = &record == replaced ? pickle.size() : record.size;
    DND_CHECK(out.size() + size + 2 * (46 + name.size()) * records.size() < 0xffffffffu && records.size() < 0xffff,
              what, " '", path, "' needs its pickle rewritten for LibTorch's reader (an OrderedDict, BUILD, "
              "SETITEM or APPEND) and is too large for that (4 GiB of records); in Python save a plain dict of "
              "tensors: torch.save(dict(model.state_dict()), path)");
    const auto crc = crc32_z(0, reinterpret_cast<const Bytef*>(data), static_cast<size_t>(size));
    entries.push_back({&name, crc, size, out.size()});
    put_little_endian(out, 0x04034b50, 4);  // local file header
    for (const auto& [v, w] : {std::pair<uint64_t, int>{20, 2}, {0, 2}, {0, 2}, {0, 2}, {0, 2}, {crc, 4}, {size, 4},
                              {size, 4}, {name.size(), 2}, {0, 2}})
      put_little_endian(out, v, w);
    out.insert(out.end(), name.begin(), name.end());
    out.insert(out.end(), data, data + size);
  }
  const uint64_t directory_at = out.size();
  for (const auto& e : entries) {
    put_little_endian(out, 0x02014b50, 4);  // central directory entry
    for (const auto& [v, w] : {std::pair<uint64_t, int>{20, 2}, {20, 2}, {0, 2}, {0, 2}, {0, 2}, {0, 2}, {e.crc, 4},
                              {e.size, 4}, {e.size, 4}, {e.name->size(), 2}, {0, 2}, {0, 2}, {0, 2}, {0, 2}, {0, 4},
                              {e.local_at, 4}})
      put_little_endian(out, v, w);
    out.insert(out.end(), e.name->begin(), e.name->end());
  }
  const uint64_t directory_size = out.size() - directory_at;
  put_little_endian(out, 0x06054b50, 4);  // end of central directory
  for (const auto& [v, w] : {std::pair<uint64_t, int>{0, 2}, {0, 2}, {entries.size(), 2}, {entries.size(), 2},
                            {directory_size, 4}, {directory_at, 4}, {0, 2}})
    put_little_endian(out, v, w);
  return out;
}

}  // namespace

std::string check_pickle(const char* data, size_t size,
                         const std::function<int64_t(const std::string&)>& storage_bytes, const std::string& source) {
  PickleChecker checker(data, size, storage_bytes, source);
  checker.run();
  std::string readable = checker.rewritten();
  if (!readable.empty()) {  // the rewritten pickle passes the same checks and needs nothing more
    PickleChecker again(readable.data(), readable.size(), storage_bytes, source + " [rewritten]");
    again.run();
    DND_CHECK(again.rewritten().empty(), source, ": internal: the rewritten pickle still needs rewriting");
  }
  return readable;
}

TorchArchive check_torch_archive(const std::vector<char>& bytes, const std::string& path, const char* what) {
  const std::string fix = "; use an earlier copy or save it again";
  DND_CHECK(!bytes.empty(), what, " '", path, "' is empty: it was probably cut off while being written");
  DND_CHECK(bytes.size() >= 4 && std::memcmp(bytes.data(), "PK\3\4", 4) == 0, what, " '", path,
            "' is not a zip archive as torch.save and dnd write them (truncated or corrupt?)", fix);
  const size_t end = find_end_record(bytes);
  DND_CHECK(end != std::string::npos, what, " '", path, "' is truncated or corrupt (no end of its zip directory)",
            fix);
  TorchArchive archive;
  const std::string comment(bytes.begin() + static_cast<std::ptrdiff_t>(end + kEndRecordBytes), bytes.end());
  if (comment.rfind(kChecksumTag, 0) == 0) {
    DND_CHECK(comment == kChecksumTag + hex(fnv1a64(bytes.data(), end + 20)), what, " '", path,
              "' does not match the checksum it was written with: its bytes changed since (bit rot, a partial "
              "copy or an edit)", fix);
    archive.has_checksum = true;
  }
  const ArchiveReader reader(bytes, path, what);
  const auto records = reader.records(end);
  const Record* pickle = nullptr;
  for (const auto& [name, record] : records) {
    const size_t slash = name.find('/');
    reader.require(slash != std::string::npos && slash > 0, fmt::format("record '{}' is outside a top folder", name));
    if (archive.top_folder.empty()) archive.top_folder = name.substr(0, slash);
    reader.require(name.compare(0, slash, archive.top_folder) == 0 && slash == archive.top_folder.size(),
                   fmt::format("records under two top folders ('{}' and '{}')", archive.top_folder,
                               name.substr(0, slash)));
    if (name.compare(slash, std::string::npos, "/data.pkl") == 0) pickle = &record;
  }
  reader.require(pickle != nullptr, "it has no data.pkl record");
  reader.require(records.count(archive.top_folder + "/version") || records.count(archive.top_folder + "/.data/version"),
                 "it has no version record");
  const std::string data_folder = archive.top_folder + "/data/";
  const std::function<int64_t(const std::string&)> storage_bytes = [&](const std::string& key) -> int64_t {
    const auto it = records.find(data_folder + key);
    return it == records.end() ? -1 : static_cast<int64_t>(it->second.size);
  };
  const std::string readable =
      check_pickle(bytes.data() + pickle->data_at, pickle->size, storage_bytes, str_cat(what, " '", path, "'"));
  if (!readable.empty()) archive.rewritten = archive_with_pickle(bytes, records, pickle, readable, path, what);
  return archive;
}

std::vector<char> with_checksum(std::vector<char> bytes) {
  const size_t end = find_end_record(bytes);
  DND_CHECK(end != std::string::npos && end + kEndRecordBytes == bytes.size(),
            "internal: the serialised checkpoint is not a zip archive without a comment");
  const std::string comment = kChecksumTag + hex(fnv1a64(bytes.data(), end + 20));
  bytes[end + 20] = static_cast<char>(comment.size() & 0xff);
  bytes[end + 21] = static_cast<char>(comment.size() >> 8);
  bytes.insert(bytes.end(), comment.begin(), comment.end());
  return bytes;
}

}  // namespace dnd
