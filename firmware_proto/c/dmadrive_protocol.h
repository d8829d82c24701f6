/* dmadrive protocol constants, generated from dmadrive.dbc by firmware_proto/codegen.py. */
/* Do not edit: change the DBC and regenerate. See PROTOCOL.md. */

#ifndef DMADRIVE_PROTOCOL_H
#define DMADRIVE_PROTOCOL_H

#include <stdint.h>

#define DMADRIVE_PROTOCOL_VERSION (2u)
#define DMADRIVE_NODE_ID_BITS (4u)
#define DMADRIVE_NODE_ID_MASK (0xFu)
#define DMADRIVE_BROADCAST_NODE_ID (0u)

/* Identifier of a node-addressed frame: base id | node id. */
#define DMADRIVE_NODE_FRAME_ID(base_id, node_id) ((uint32_t)(base_id) | ((uint32_t)(node_id) & DMADRIVE_NODE_ID_MASK))
/* Base id (node id 0) of a received identifier. */
#define DMADRIVE_BASE_FRAME_ID(frame_id) ((uint32_t)(frame_id) & ~DMADRIVE_NODE_ID_MASK)

#define DMADRIVE_SYNC_NODE_ADDRESSED (0u)
#define DMADRIVE_COMMAND_NODE_ADDRESSED (0u)
#define DMADRIVE_FEEDBACK_NODE_ADDRESSED (1u)
#define DMADRIVE_STATE_REQUEST_NODE_ADDRESSED (1u)
#define DMADRIVE_HEARTBEAT_NODE_ADDRESSED (1u)
#define DMADRIVE_PARAM_SET_NODE_ADDRESSED (1u)
#define DMADRIVE_PARAM_GET_NODE_ADDRESSED (1u)
#define DMADRIVE_PARAM_REPLY_NODE_ADDRESSED (1u)
#define DMADRIVE_ARM_NODE_ADDRESSED (1u)
#define DMADRIVE_ARM_REPLY_NODE_ADDRESSED (1u)

#endif /* DMADRIVE_PROTOCOL_H */
