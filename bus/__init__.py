"""The bus contract: key expressions, protobuf messages, strict codecs, the service registry, sessions."""
