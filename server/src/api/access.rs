//! Who may call what. With a token configured every endpoint but `/health`, `/login` and
//! the page's static files needs a credential: the full token (`Authorization: Bearer`), the
//! read-only token (GET and HEAD only), or the session cookie `POST /login` sets for the page
//! and its `EventSource`. Tokens are compared in constant time; refused tokens are logged
//! and, past [`MAX_FAILURES`] a minute from one address, answered 429 until the minute is out.

use super::*;
use axum::extract::ConnectInfo;
use std::collections::HashMap;
use std::net::IpAddr;
use std::time::Instant;

/// Failed attempts one address may make per [`FAILURE_WINDOW`] before it is refused.
pub(super) const MAX_FAILURES: u32 = 10;
const FAILURE_WINDOW: Duration = Duration::from_secs(60);
/// A session cookie's life.
const SESSION_LIFE: Duration = Duration::from_secs(12 * 3600);
/// The session cookie's name.
pub(super) const SESSION_COOKIE: &str = "ispace_session";

/// What a credential allows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Role {
    /// Everything.
    Full,
    /// GET and HEAD.
    Read,
}

/// Sessions of the page and the failed attempts per address.
#[derive(Default)]
pub(super) struct Access {
    sessions: Mutex<HashMap<String, (Role, Instant)>>,
    failures: Mutex<HashMap<IpAddr, (u32, Instant)>>,
}

/// Equality whose time does not depend on where two strings differ.
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    let mut differ = a.len() ^ b.len();
    for i in 0..a.len().max(b.len()) {
        differ |= usize::from(a.get(i).copied().unwrap_or(0) ^ b.get(i).copied().unwrap_or(0xff));
    }
    differ == 0
}

impl Access {
    /// The role of a presented token, if it is one of the configured ones.
    fn role_of_token(config: &ServerConfig, given: &str) -> Option<Role> {
        // Both compared, whichever matches: the time tells nothing of which one is set.
        let full = config.token.as_deref().is_some_and(|t| constant_time_eq(t.as_bytes(), given.as_bytes()));
        let read = config.read_token.as_deref().is_some_and(|t| constant_time_eq(t.as_bytes(), given.as_bytes()));
        if full {
            Some(Role::Full)
        } else if read {
            Some(Role::Read)
        } else {
            None
        }
    }

    /// The role of a session id, while it lives.
    fn role_of_session(&self, id: &str) -> Option<Role> {
        let mut sessions = self.sessions.lock().ok()?;
        let now = Instant::now();
        sessions.retain(|_, (_, started)| now.duration_since(*started) < SESSION_LIFE);
        sessions.iter().find(|(known, _)| constant_time_eq(known.as_bytes(), id.as_bytes())).map(|(_, (role, _))| *role)
    }

    /// A new session for `role`: its id, 32 bytes from the OS, in hex.
    fn open_session(&self, role: Role) -> Option<String> {
        let mut bytes = [0u8; 32];
        getrandom::fill(&mut bytes).ok()?;
        let id: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
        self.sessions.lock().ok()?.insert(id.clone(), (role, Instant::now()));
        Some(id)
    }

    /// Whether `address` has used up its failed attempts for now.
    fn blocked(&self, address: IpAddr) -> bool {
        let Ok(failures) = self.failures.lock() else { return false };
        failures.get(&address).is_some_and(|(count, since)| *count >= MAX_FAILURES && since.elapsed() < FAILURE_WINDOW)
    }

    /// Counts a failed attempt from `address`.
    fn failed(&self, address: IpAddr, path: &str) {
        let Ok(mut failures) = self.failures.lock() else { return };
        let entry = failures.entry(address).or_insert((0, Instant::now()));
        if entry.1.elapsed() >= FAILURE_WINDOW {
            *entry = (0, Instant::now());
        }
        entry.0 += 1;
        tracing::warn!(client = %address, path, refused_last_minute = entry.0, "refused credentials");
    }
}

/// The client's address (unspecified where the server was not given it, as in-process).
fn client_address(extensions: &axum::http::Extensions) -> IpAddr {
    extensions.get::<ConnectInfo<SocketAddr>>().map_or(IpAddr::from([0, 0, 0, 0]), |ConnectInfo(address)| address.ip())
}

/// The session cookie's value in a request.
fn session_cookie(request: &Request) -> Option<&str> {
    request
        .headers()
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .find_map(|cookies| cookies.split(';').find_map(|c| c.trim().strip_prefix(SESSION_COOKIE)?.strip_prefix('=')))
}

/// Paths anyone may fetch: liveness, the login, the page's own files (no data in them).
fn public(path: &str) -> bool {
    matches!(path, "/" | "/app.js" | "/style.css" | "/api/v1/health" | "/api/v1/login")
}

/// Checks a request's credentials against the configured tokens: `Err` is the answer to
/// give instead.
pub(super) fn check(state: &AppState, request: &Request) -> Result<(), Problem> {
    let config = &state.config;
    let path = request.uri().path();
    if (config.token.is_none() && config.read_token.is_none()) || public(path) {
        return Ok(());
    }
    let address = client_address(request.extensions());
    if state.access.blocked(address) {
        return Err(Problem::new(
            StatusCode::TOO_MANY_REQUESTS,
            "too many refused credentials from this address: try again in a minute",
        ));
    }
    let bearer = request
        .headers()
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "));
    match (bearer, session_cookie(request)) {
        (Some(token), _) => {
            let role = Access::role_of_token(config, token);
            if role.is_none() {
                // Only a presented token counts as a guess: a session id is 256 random bits,
                // and a page whose session ran out must not lock its address out.
                state.access.failed(address, path);
            }
            allowed(role, request.method())
        }
        (None, Some(session)) => allowed(state.access.role_of_session(session), request.method()),
        (None, None) => Err(Problem::new(
            StatusCode::UNAUTHORIZED,
            "this server needs a token: Authorization: Bearer TOKEN, or log in on the page",
        )),
    }
}

/// What a credential of `role` (`None`: not this server's) may do with `method`.
fn allowed(role: Option<Role>, method: &Method) -> Result<(), Problem> {
    match role {
        None => Err(Problem::new(StatusCode::UNAUTHORIZED, "the token or session is not this server's")),
        Some(Role::Read) if !matches!(*method, Method::GET | Method::HEAD) => {
            Err(Problem::new(StatusCode::FORBIDDEN, "the read-only token cannot change anything"))
        }
        Some(_) => Ok(()),
    }
}

/// `POST /login` `{"token": "..."}`: a session cookie (HttpOnly, SameSite=Strict) of the
/// token's role, for the page and its event stream.
#[utoipa::path(post, path = "/login", tag = "access",
    summary = "A session cookie (HttpOnly, SameSite=Strict, 12 h) of a token's role, for the page and its event stream",
    request_body = super::openapi::LoginRequest,
    responses((status = 200, body = serde_json::Value, description = "`{role: full | read}` and a Set-Cookie header"),
        (status = 400, body = super::ProblemJson), (status = 401, body = super::ProblemJson), (status = 429, body = super::ProblemJson)))]
pub(super) async fn login(
    State(state): State<Arc<AppState>>,
    ConnectInfoOrNot(address): ConnectInfoOrNot,
    body: axum::body::Bytes,
) -> Response {
    if state.access.blocked(address) {
        return Problem::new(StatusCode::TOO_MANY_REQUESTS, "too many refused credentials from this address")
            .into_response();
    }
    let token = serde_json::from_slice::<super::openapi::LoginRequest>(&body).ok().map(|r| r.token);
    let Some(token) = token else {
        return Problem::new(StatusCode::BAD_REQUEST, "the body must be {\"token\": \"...\"}").into_response();
    };
    let Some(role) = Access::role_of_token(&state.config, &token) else {
        state.access.failed(address, "/api/v1/login");
        return Problem::new(StatusCode::UNAUTHORIZED, "not this server's token").into_response();
    };
    let Some(id) = state.access.open_session(role) else {
        return Problem::new(StatusCode::INTERNAL_SERVER_ERROR, "no randomness for a session id").into_response();
    };
    let cookie =
        format!("{SESSION_COOKIE}={id}; HttpOnly; SameSite=Strict; Path=/; Max-Age={}", SESSION_LIFE.as_secs());
    let role_name = if role == Role::Full { "full" } else { "read" };
    ([(header::SET_COOKIE, cookie)], Json(serde_json::json!({"role": role_name}))).into_response()
}

/// The client's address as an extractor that never fails (unspecified in-process).
pub(super) struct ConnectInfoOrNot(pub IpAddr);

impl<S: Send + Sync> axum::extract::FromRequestParts<S> for ConnectInfoOrNot {
    type Rejection = std::convert::Infallible;

    async fn from_request_parts(parts: &mut axum::http::request::Parts, _: &S) -> Result<Self, Self::Rejection> {
        Ok(Self(client_address(&parts.extensions)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_time_equality_is_equality() {
        for (a, b) in [("", ""), ("abc", "abc"), ("abc", "abd"), ("abc", "ab"), ("", "x"), ("x\0", "x")] {
            assert_eq!(constant_time_eq(a.as_bytes(), b.as_bytes()), a == b, "{a:?} {b:?}");
        }
    }
}
