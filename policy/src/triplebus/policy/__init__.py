"""The robot policy contract: what a policy program may call and touch, checked and enforced.

- `triplebus.policy.api`: the built-in `pri` API as data (signatures, docs, parameters,
  return kinds, direction words, the pose offset);
- `triplebus.policy.names`: the builtins and `np`/`math` members a program may name;
- `triplebus.policy.check`: the static allow-list check every component runs on policy code;
- the policy process (`_process`, `_zygote`, `_facade`, `wire`): how one program runs in a
  process of its own, with facades instead of modules, talking to the robot over a pipe.

Importing this package imports nothing else: the policy process loads its modules inside a
sandbox whose filesystem holds only the interpreter, numpy, msgspec and this package.
"""
