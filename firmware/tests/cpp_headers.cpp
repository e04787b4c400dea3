// The core's headers from C++, as src/main.cpp uses them: C linkage, no C-only constructs.
#include "../core/node.h"

namespace {

bool nothing_kept(void *, uint8_t *)
{
    return false;
}

bool nothing_stored(void *, const uint8_t *)
{
    return false;
}

const node_storage_t storage = {nothing_kept, nothing_stored, nullptr};  // C++ functions, as main.cpp's

}  // namespace

int main()
{
    static node_t node;
    node_init(&node, "1.0.0", 1, WIRE_CAP_TWO_CHANNELS, &storage);
    node_inputs_t in = {};
    node_outputs_t out = {};
    node_tick(&node, 1000, 1000, &in, &out);
    return out.enable[0] || out.enable[1] ? 1 : 0;  // no session: both drivers off
}
