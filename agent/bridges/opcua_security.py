"""Who may talk to the OPC UA bridge: policies, certificates, users (asyncua).

- Security policies: ``Basic256Sha256_SignAndEncrypt`` by default (newer
  ``Aes256Sha256RsaPss_SignAndEncrypt`` / ``Aes128Sha256RsaOaep_SignAndEncrypt`` may
  be listed); ``NoSecurity`` only when listed explicitly.
- Client application certificates are checked against a trust folder of CA or client
  certificates (asyncua ``TrustStore`` + ``CertificateValidator``, TRUSTED_VALIDATION);
  an untrusted certificate is refused with BadCertificateUntrusted.
- User tokens: username/password from a users file (``name:password[:role]`` per line,
  like the zenoh router's dictionary; role ``operator`` (default) may call the condition
  methods, ``viewer`` may only read and subscribe). Anonymous is off unless
  ``allow_anonymous`` (anonymous sessions are viewers).
- :data:`CALLER` holds the calling session's user while a method runs, so an
  Acknowledge is logged and sent to the agent with the operator's name.
"""

from __future__ import annotations

import contextvars
import hmac
from dataclasses import dataclass
from pathlib import Path

from asyncua import ua
from asyncua.crypto.permission_rules import User, UserRole
from asyncua.crypto.truststore import TrustStore
from asyncua.crypto.validator import CertificateValidator, CertificateValidatorOptions
from asyncua.server.internal_session import InternalSession

from pwmp.models.core.errors import PwmpError

ANONYMOUS = "anonymous"
CALLER: contextvars.ContextVar = contextvars.ContextVar("pwmp_opcua_caller", default=None)
ROLES = ("operator", "viewer")
POLICIES = {name: getattr(ua.SecurityPolicyType, name) for name in (
    "NoSecurity", "Basic256Sha256_Sign", "Basic256Sha256_SignAndEncrypt",
    "Aes128Sha256RsaOaep_Sign", "Aes128Sha256RsaOaep_SignAndEncrypt",
    "Aes256Sha256RsaPss_Sign", "Aes256Sha256RsaPss_SignAndEncrypt")}


class SecurityConfigError(PwmpError):
    """A users file or certificate setting that cannot be used."""


@dataclass(frozen=True)
class Operator:
    """The identity of a session: ``name`` and ``role`` (operator or viewer)."""

    name: str
    role: str

    @property
    def may_command(self) -> bool:
        return self.role == "operator"


def read_users(path: Path) -> dict[str, tuple[str, str]]:
    """``{name: (password, role)}`` from a ``name:password[:role]`` file."""
    users = {}
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise SecurityConfigError(f"{path}: cannot read the OPC UA users file ({exc})") \
            from None
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        parts = line.split(":")
        if len(parts) not in (2, 3) or not parts[0] or not parts[1]:
            raise SecurityConfigError(f"{path}:{n}: expected name:password[:role]")
        if parts[0] == ANONYMOUS:
            raise SecurityConfigError(f"{path}:{n}: {ANONYMOUS!r} is reserved for "
                                      "anonymous sessions")
        role = parts[2] if len(parts) == 3 else "operator"
        if role not in ROLES:
            raise SecurityConfigError(f"{path}:{n}: role {role!r} is not one of {ROLES}")
        users[parts[0]] = (parts[1], role)
    return users


class PasswordUserManager:
    """asyncua user manager: a known user with the right password, else refused
    (BadUserAccessDenied); anonymous only when allowed."""

    def __init__(self, users: dict[str, tuple[str, str]], allow_anonymous: bool = False):
        self.users, self.allow_anonymous = users, allow_anonymous

    def get_user(self, iserver, username=None, password=None, certificate=None):
        if username is None:     # asyncua's Anonymous role may not even read: a
            # User role named "anonymous", a viewer by :meth:`operator` (our variables
            # are read-only, so it cannot write either)
            return User(role=UserRole.User, name=ANONYMOUS) if self.allow_anonymous \
                else None
        known = self.users.get(username)
        given = password.encode() if isinstance(password, str) else (password or b"")
        if known is None or not hmac.compare_digest(known[0].encode(), given):
            return None
        return User(role=UserRole.User, name=username)

    def operator(self, user) -> Operator:
        """The :class:`Operator` of a session's user (anonymous: a viewer)."""
        if user is None or user.name not in self.users:
            return Operator(getattr(user, "name", None) or ANONYMOUS, "viewer")
        return Operator(user.name, self.users[user.name][1])


class _Session(InternalSession):
    """An internal session that publishes its user in :data:`CALLER` during calls."""

    async def call(self, params):
        token = CALLER.set(self.user)
        try:
            return await super().call(params)
        finally:
            CALLER.reset(token)


def hook_sessions(server) -> None:
    """Make every new session a :class:`_Session` (the one hook asyncua offers
    for knowing the caller of a method)."""
    iserver = server.iserver

    def create_session(name, user=User(role=UserRole.Anonymous), external=False):
        return _Session(iserver, iserver.aspace, iserver.subscription_service, name,
                        user=user, external=external)

    iserver.create_session = create_session


async def configure(server, *, policies, certificate: Path | None,
                    private_key: Path | None, trust: Path | None,
                    users: PasswordUserManager) -> None:
    """Apply policies, the server certificate, client trust and user tokens."""
    unknown = [p for p in policies if p not in POLICIES]
    if unknown or not policies:
        raise SecurityConfigError(f"security policies {unknown or policies} not among "
                                  f"{sorted(POLICIES)}")
    server.set_security_policy([POLICIES[p] for p in policies])
    secure = any(p != "NoSecurity" for p in policies)
    if secure or certificate is not None:
        # NoSecurity with a certificate still encrypts the user's password with it
        if certificate is None or private_key is None:
            raise SecurityConfigError("a secure policy needs opcua.certificate and "
                                      "opcua.private_key")
        if trust is None:
            raise SecurityConfigError("a secure policy needs opcua.trust (a folder of "
                                      "trusted client or CA certificates)")
        for p in (certificate, private_key):
            if not Path(p).is_file():
                raise SecurityConfigError(f"{p}: file not found")
        if not Path(trust).is_dir():
            raise SecurityConfigError(f"{trust}: not a folder")
        await server.load_certificate(str(certificate))
        await server.load_private_key(str(private_key))
        store = TrustStore([Path(trust)], [])
        await store.load()
        server.set_certificate_validator(CertificateValidator(
            CertificateValidatorOptions.TRUSTED_VALIDATION
            | CertificateValidatorOptions.PEER_CLIENT, store))
    tokens = [ua.UserNameIdentityToken] + ([ua.AnonymousIdentityToken]
                                           if users.allow_anonymous else [])
    server.set_identity_tokens(tokens)
    server.iserver.user_manager = users
    hook_sessions(server)


def user_manager(settings) -> PasswordUserManager:
    """The users of ``settings`` (an ``OpcUaSettings``): its users file, anonymous
    viewers if allowed; a server nobody could use is refused."""
    if settings.users_file is None and not settings.allow_anonymous:
        raise SecurityConfigError("no user may connect: give --users-file (or "
                                  "--allow-anonymous for a read-only server)")
    return PasswordUserManager(read_users(settings.users_file) if settings.users_file
                               else {}, settings.allow_anonymous)
